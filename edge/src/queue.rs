//! A bounded hand-over from the capture thread to inference that drops the oldest item when
//! full: a unit that falls behind processes the newest frame, never a growing backlog.

use std::collections::VecDeque;
use std::sync::{Condvar, Mutex};
use std::time::Duration;

/// The queue; share it in an `Arc`.
#[derive(Debug)]
pub struct DropOldest<T> {
    inner: Mutex<Inner<T>>,
    ready: Condvar,
    capacity: usize,
}

#[derive(Debug)]
struct Inner<T> {
    items: VecDeque<T>,
    dropped: u64,
    closed: bool,
}

/// What [`DropOldest::pop`] returned.
#[derive(Debug, PartialEq, Eq)]
pub enum Pop<T> {
    /// The oldest waiting item.
    Item(T),
    /// Nothing arrived within the timeout.
    Empty,
    /// The producer closed the queue and it is drained.
    Closed,
}

impl<T> DropOldest<T> {
    /// A queue holding at most `capacity` items (at least 1).
    pub fn new(capacity: usize) -> Self {
        DropOldest {
            inner: Mutex::new(Inner {
                items: VecDeque::new(),
                dropped: 0,
                closed: false,
            }),
            ready: Condvar::new(),
            capacity: capacity.max(1),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Inner<T>> {
        // A panic while holding the lock leaves plain data behind; keep using it.
        self.inner.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Adds an item, dropping the oldest if full; returns whether one was dropped.
    pub fn push(&self, item: T) -> bool {
        let mut g = self.lock();
        let dropped = if g.items.len() >= self.capacity {
            g.items.pop_front();
            g.dropped += 1;
            true
        } else {
            false
        };
        g.items.push_back(item);
        drop(g);
        self.ready.notify_one();
        dropped
    }

    /// Waits up to `timeout` for an item.
    pub fn pop(&self, timeout: Duration) -> Pop<T> {
        let g = self.lock();
        let (mut g, _) = self
            .ready
            .wait_timeout_while(g, timeout, |i| i.items.is_empty() && !i.closed)
            .unwrap_or_else(|e| e.into_inner());
        match g.items.pop_front() {
            Some(t) => Pop::Item(t),
            None if g.closed => Pop::Closed,
            None => Pop::Empty,
        }
    }

    /// Items dropped so far.
    pub fn dropped(&self) -> u64 {
        self.lock().dropped
    }

    /// Marks the end of input; waiting consumers wake up.
    pub fn close(&self) {
        self.lock().closed = true;
        self.ready.notify_all();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_full_queue_drops_the_oldest_and_counts() {
        let q = DropOldest::new(2);
        assert!(!q.push(1));
        assert!(!q.push(2));
        assert!(q.push(3));
        assert_eq!(q.dropped(), 1);
        assert_eq!(q.pop(Duration::ZERO), Pop::Item(2));
        assert_eq!(q.pop(Duration::ZERO), Pop::Item(3));
        assert_eq!(q.pop(Duration::from_millis(1)), Pop::Empty);
        q.close();
        assert_eq!(q.pop(Duration::from_secs(5)), Pop::Closed);
    }

    #[test]
    fn a_consumer_wakes_for_a_producer_thread() {
        let q = std::sync::Arc::new(DropOldest::new(4));
        let p = q.clone();
        let t = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(20));
            p.push(7u32);
        });
        assert_eq!(q.pop(Duration::from_secs(10)), Pop::Item(7));
        t.join().unwrap();
    }
}
