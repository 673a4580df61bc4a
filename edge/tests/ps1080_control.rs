//! The PS1080 control channel against a scripted USB transport: exact request bytes, reply
//! scanning, multi-read replies, stale ids, NACKs, retries, timeouts, stalls and disconnects.

use std::collections::VecDeque;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use edge::ps1080::control::{encode_reply, Request};
use edge::ps1080::{
    ControlChannel, ControlError, ControlSetup, ControlTimings, NackCode, Opcode, UsbError,
    UsbTransport,
};

type Responder = dyn Fn(&Request<'_>, usize) -> Vec<Result<Vec<u8>, UsbError>> + Send + Sync;

/// A transport that answers each command with reads a test scripts.
struct Script {
    /// Every control OUT, in order.
    sent: Mutex<Vec<Vec<u8>>>,
    /// Reads waiting for the host.
    reads: Mutex<VecDeque<Result<Vec<u8>, UsbError>>>,
    /// Errors for the next control OUT calls.
    out_errors: Mutex<VecDeque<UsbError>>,
    /// Maps (request, how many requests came before) to the reads it causes.
    respond: Box<Responder>,
}

impl Script {
    fn new(
        respond: impl Fn(&Request<'_>, usize) -> Vec<Result<Vec<u8>, UsbError>> + Send + Sync + 'static,
    ) -> Arc<Self> {
        Arc::new(Self {
            sent: Mutex::new(Vec::new()),
            reads: Mutex::new(VecDeque::new()),
            out_errors: Mutex::new(VecDeque::new()),
            respond: Box::new(respond),
        })
    }

    fn sent(&self) -> Vec<Vec<u8>> {
        self.sent.lock().expect("lock").clone()
    }
}

impl UsbTransport for Script {
    fn control_out(
        &self,
        setup: ControlSetup,
        data: &[u8],
        _: Duration,
    ) -> Result<usize, UsbError> {
        assert_eq!(setup, ControlSetup::PS1080_OUT);
        if let Some(e) = self.out_errors.lock().expect("lock").pop_front() {
            return Err(e);
        }
        let n = {
            let mut sent = self.sent.lock().expect("lock");
            sent.push(data.to_vec());
            sent.len() - 1
        };
        let req = Request::decode(data).expect("a well-formed request");
        let reads = (self.respond)(&req, n);
        self.reads.lock().expect("lock").extend(reads);
        Ok(data.len())
    }

    fn control_in(
        &self,
        setup: ControlSetup,
        buf: &mut [u8],
        timeout: Duration,
    ) -> Result<usize, UsbError> {
        assert_eq!(setup, ControlSetup::PS1080_IN);
        assert_eq!(buf.len(), 512);
        match self.reads.lock().expect("lock").pop_front() {
            Some(Ok(b)) => {
                buf[..b.len()].copy_from_slice(&b);
                Ok(b.len())
            }
            Some(Err(e)) => Err(e),
            None => {
                std::thread::sleep(timeout.min(Duration::from_millis(2)));
                Err(UsbError::Timeout)
            }
        }
    }

    fn bulk_in(&self, _: u8, _: &mut [u8], _: Duration) -> Result<usize, UsbError> {
        Err(UsbError::Timeout)
    }

    fn claim_interface(&self, _: u8) -> Result<(), UsbError> {
        Ok(())
    }

    fn set_alternate_setting(&self, _: u8, _: u8) -> Result<(), UsbError> {
        Ok(())
    }
}

fn ack(req: &Request<'_>, data: &[u8]) -> Vec<Result<Vec<u8>, UsbError>> {
    vec![Ok(encode_reply(req.opcode, req.id, NackCode::ACK, data))]
}

fn timings() -> ControlTimings {
    ControlTimings {
        command_timeout: Duration::from_millis(60),
        ..ControlTimings::fast()
    }
}

fn channel(s: &Arc<Script>) -> ControlChannel<Script> {
    ControlChannel::new(s.clone(), timings())
}

#[test]
fn request_bytes_and_a_reply_after_junk() {
    let s = Script::new(|req, _| {
        let mut r = vec![0xde, 0xad, 0x52];
        r.extend(encode_reply(
            req.opcode,
            req.id,
            NackCode::ACK,
            &[8, 5, 0x22, 0, 0x20, 0x20, 0x21, 0, 0, 0, 0, 0],
        ));
        vec![Ok(r)]
    });
    let mut c = channel(&s);
    let d = c.execute(Opcode::GET_VERSION, &[]).expect("version");
    assert_eq!(d, [8, 5, 0x22, 0, 0x20, 0x20, 0x21, 0, 0, 0, 0, 0]);
    c.set_param(6, 2).expect("set");
    assert_eq!(
        s.sent(),
        [
            vec![0x47, 0x4d, 0, 0, 0, 0, 0, 0],
            vec![0x47, 0x4d, 2, 0, 3, 0, 1, 0, 6, 0, 2, 0],
        ]
    );
}

#[test]
fn a_reply_spread_over_reads_is_joined() {
    // 168 bytes of data cut inside the header, inside the data, with an empty read between;
    // and a 600-byte reply longer than one 512-byte packet.
    for len in [168usize, 600] {
        let data: Vec<u8> = (0..len).map(|i| (i * 7) as u8).collect();
        let d2 = data.clone();
        let s = Script::new(move |req, _| {
            let r = encode_reply(req.opcode, req.id, NackCode::ACK, &d2);
            let cuts = [0, 5, 130, r.len().min(512), r.len()];
            let mut reads: Vec<Result<Vec<u8>, UsbError>> = Vec::new();
            for w in cuts.windows(2) {
                if w[0] < w[1] {
                    reads.push(Ok(r[w[0]..w[1]].to_vec()));
                    reads.push(Ok(Vec::new()));
                }
            }
            reads
        });
        let mut c = channel(&s);
        let got = c.execute(Opcode::GET_FIXED_PARAMS, &[0, 0]).expect("reply");
        assert_eq!(got, data, "{len}");
    }
}

#[test]
fn stale_replies_are_skipped_and_named_when_nothing_else_comes() {
    let s = Script::new(|req, _| {
        let mut r = vec![Ok(encode_reply(
            req.opcode,
            req.id.wrapping_sub(3),
            NackCode::ACK,
            &[],
        ))];
        r.extend(ack(req, &[42, 0]));
        r
    });
    let mut c = channel(&s);
    assert_eq!(c.get_param(21).expect("param"), 42);
    assert_eq!(c.stats().stale_replies, 1);

    let s = Script::new(|req, _| {
        vec![Ok(encode_reply(
            req.opcode,
            req.id.wrapping_add(9),
            NackCode::ACK,
            &[],
        ))]
    });
    let mut c = channel(&s);
    let e = c.execute(Opcode::KEEP_ALIVE, &[]).expect_err("stale only");
    assert_eq!(
        e,
        ControlError::ReplyIdMismatch {
            opcode: Opcode::KEEP_ALIVE,
            expected: 0,
            got: 9
        }
    );
}

#[test]
fn wrong_opcode_and_bad_data_are_errors() {
    let s = Script::new(|req, _| {
        vec![Ok(encode_reply(
            Opcode::GET_MODE,
            req.id,
            NackCode::ACK,
            &[],
        ))]
    });
    let mut c = channel(&s);
    assert_eq!(
        c.execute(Opcode::GET_PARAM, &[1, 0]),
        Err(ControlError::OpcodeMismatch {
            sent: Opcode::GET_PARAM,
            got: Opcode::GET_MODE
        })
    );
    let s = Script::new(|req, _| ack(req, &[1, 2, 3, 4]));
    let mut c = channel(&s);
    let e = c.get_param(1).expect_err("two words");
    assert!(matches!(e, ControlError::BadReply { opcode, .. } if opcode == Opcode::GET_PARAM));
    // A reply that announces more data than ever arrives.
    let s = Script::new(|req, _| {
        let mut r = encode_reply(req.opcode, req.id, NackCode::ACK, &[0; 20]);
        r.truncate(16);
        vec![Ok(r)]
    });
    let mut c = channel(&s);
    let e = c.execute(Opcode::GET_PARAM, &[1, 0]).expect_err("short");
    assert!(
        e.to_string().contains("20 data bytes, only 6 arrived"),
        "{e}"
    );
}

#[test]
fn nacks_and_not_ready_retries() {
    let s = Script::new(|req, _| {
        vec![Ok(encode_reply(
            req.opcode,
            req.id,
            NackCode::BAD_PARAMS,
            &[],
        ))]
    });
    let mut c = channel(&s);
    assert_eq!(
        c.get_param(5),
        Err(ControlError::Nack {
            opcode: Opcode::GET_PARAM,
            code: NackCode::BAD_PARAMS
        })
    );
    assert_eq!(s.sent().len(), 1);

    // Not ready twice, then ACK: three requests with fresh ids.
    let s = Script::new(|req, n| {
        if n < 2 {
            vec![Ok(encode_reply(
                req.opcode,
                req.id,
                NackCode::NOT_READY,
                &[],
            ))]
        } else {
            ack(req, &[7, 0])
        }
    });
    let mut c = channel(&s);
    assert_eq!(c.get_param(5), Ok(7));
    let ids: Vec<u16> = s
        .sent()
        .iter()
        .map(|r| u16::from_le_bytes([r[6], r[7]]))
        .collect();
    assert_eq!(ids, [0, 1, 2]);
    // Never ready: three attempts in all.
    let s = Script::new(|req, _| {
        vec![Ok(encode_reply(
            req.opcode,
            req.id,
            NackCode::NOT_READY,
            &[],
        ))]
    });
    let mut c = channel(&s);
    assert!(matches!(
        c.get_param(5),
        Err(ControlError::Nack { code, .. }) if code == NackCode::NOT_READY
    ));
    assert_eq!(s.sent().len(), 3);
}

#[test]
fn set_param_retry_rule() {
    // NACK 1 (unknown) and timeouts are retried up to 5 attempts; NACK 5 and NACK 2 end at once.
    for (code, attempts) in [
        (Some(NackCode::UNKNOWN), 5),
        (Some(NackCode::BAD_PARAMS), 1),
        (Some(NackCode::INVALID_COMMAND), 1),
        (None, 5),
    ] {
        let s = Script::new(move |req, _| match code {
            Some(c) => vec![Ok(encode_reply(req.opcode, req.id, c, &[]))],
            None => Vec::new(),
        });
        let mut c = ControlChannel::new(
            s.clone(),
            ControlTimings {
                command_timeout: Duration::from_millis(10),
                ..ControlTimings::fast()
            },
        );
        let e = c.set_param(19, 1).expect_err("fails");
        assert_eq!(s.sent().len(), attempts, "{code:?}");
        match code {
            Some(code) => assert_eq!(
                e,
                ControlError::Nack {
                    opcode: Opcode::SET_PARAM,
                    code
                }
            ),
            None => assert!(matches!(e, ControlError::Timeout { .. })),
        }
    }
}

#[test]
fn timeouts_and_empty_reads() {
    let s = Script::new(|_, _| Vec::new());
    let mut c = channel(&s);
    let t0 = Instant::now();
    let e = c.execute(Opcode::GET_VERSION, &[]).expect_err("silent");
    assert!(t0.elapsed() >= Duration::from_millis(60));
    assert!(
        matches!(e, ControlError::Timeout { opcode, waited } if opcode == Opcode::GET_VERSION && waited >= Duration::from_millis(60))
    );
    assert!(e
        .to_string()
        .starts_with("no reply to GET_VERSION (0) within"));
    // Empty reads and timeouts before the reply are waited out.
    let s = Script::new(|req, _| {
        let mut r = vec![Ok(Vec::new()), Err(UsbError::Timeout), Ok(vec![1, 2, 3])];
        r.extend(ack(req, &[]));
        r
    });
    let mut c = channel(&s);
    assert_eq!(c.execute(Opcode::KEEP_ALIVE, &[]), Ok(Vec::new()));
    assert!(c.stats().empty_reads >= 3);
}

#[test]
fn usb_failures() {
    // Sends are retried on timeout and stall ...
    let s = Script::new(|req, _| ack(req, &[]));
    s.out_errors
        .lock()
        .expect("lock")
        .extend([UsbError::Timeout, UsbError::Pipe]);
    let mut c = channel(&s);
    assert_eq!(c.execute(Opcode::KEEP_ALIVE, &[]), Ok(Vec::new()));
    assert_eq!(c.stats().send_retries, 2);
    // ... five times at most.
    let s = Script::new(|req, _| ack(req, &[]));
    s.out_errors
        .lock()
        .expect("lock")
        .extend(std::iter::repeat_n(UsbError::Pipe, 5));
    let mut c = channel(&s);
    assert_eq!(
        c.execute(Opcode::KEEP_ALIVE, &[]),
        Err(ControlError::Usb {
            opcode: Opcode::KEEP_ALIVE,
            source: UsbError::Pipe
        })
    );
    // A stalled reply read is not retried.
    let s = Script::new(|_, _| vec![Err(UsbError::Pipe)]);
    let mut c = channel(&s);
    assert_eq!(
        c.execute(Opcode::GET_MODE, &[]),
        Err(ControlError::Usb {
            opcode: Opcode::GET_MODE,
            source: UsbError::Pipe
        })
    );
    // A vanished device, on either direction.
    let s = Script::new(|_, _| vec![Err(UsbError::NoDevice)]);
    let mut c = channel(&s);
    assert_eq!(
        c.set_param(6, 0),
        Err(ControlError::Disconnected {
            opcode: Opcode::SET_PARAM
        })
    );
    assert_eq!(s.sent().len(), 1);
    s.out_errors
        .lock()
        .expect("lock")
        .push_back(UsbError::NoDevice);
    assert_eq!(
        c.execute(Opcode::KEEP_ALIVE, &[]),
        Err(ControlError::Disconnected {
            opcode: Opcode::KEEP_ALIVE
        })
    );
}
