//! The 15 ITOP joints, a skeleton's joint positions, and their lossless packed wire form.
//!
//! Positions are millimetres in the sensor's camera frame (X right, Y up, Z forward), `i16`
//! per axis. On the wire a skeleton is one postcard byte string:
//!
//! ```text
//! torso x, y, z        3 x i16 LE (joint 8, the reference)
//! widths               u16 LE: bits 0-4 = wx, 5-9 = wy, 10-14 = wz (each 0..=16), bit 15 = 0
//! offsets              for each joint j != 8 in ITOP order, for x, y, z: (p[j] - torso)
//!                      wrapping to i16, as a two's-complement field of w bits, packed
//!                      LSB-first; the last byte is zero-padded
//! ```
//!
//! Each width is the fewest bits that hold every offset on that axis (0 when all are zero), so
//! the encoding is canonical: a standing adult packs into about 64 bytes instead of the 90 of
//! plain `i16`s, which is what keeps a one-person frame under 128 bytes. Decoding checks the
//! widths, the length, the padding and canonicity, and never panics.

use core::fmt;

use postcard::experimental::max_size::MaxSize;
use serde::de::{self, Deserializer, SeqAccess, Visitor};
use serde::ser::{SerializeTuple, Serializer};
use serde::{Deserialize, Serialize};

/// Number of joints in an ITOP skeleton.
pub const JOINT_COUNT: usize = 15;

/// The 15 ITOP joints, in ITOP order. "Right" is the person's right.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[repr(u8)]
#[allow(missing_docs)]
pub enum Joint {
    Head = 0,
    Neck = 1,
    RShoulder = 2,
    LShoulder = 3,
    RElbow = 4,
    LElbow = 5,
    RHand = 6,
    LHand = 7,
    Torso = 8,
    RHip = 9,
    LHip = 10,
    RKnee = 11,
    LKnee = 12,
    RFoot = 13,
    LFoot = 14,
}

impl Joint {
    /// All joints in ITOP order.
    pub const ALL: [Joint; JOINT_COUNT] = [
        Joint::Head,
        Joint::Neck,
        Joint::RShoulder,
        Joint::LShoulder,
        Joint::RElbow,
        Joint::LElbow,
        Joint::RHand,
        Joint::LHand,
        Joint::Torso,
        Joint::RHip,
        Joint::LHip,
        Joint::RKnee,
        Joint::LKnee,
        Joint::RFoot,
        Joint::LFoot,
    ];

    /// Index in ITOP order.
    pub const fn index(self) -> usize {
        self as usize
    }

    /// The joint at ITOP index `i`, if there is one.
    pub const fn from_index(i: usize) -> Option<Joint> {
        if i < JOINT_COUNT {
            Some(Joint::ALL[i])
        } else {
            None
        }
    }

    /// ITOP's name for the joint.
    pub const fn name(self) -> &'static str {
        match self {
            Joint::Head => "Head",
            Joint::Neck => "Neck",
            Joint::RShoulder => "R Shoulder",
            Joint::LShoulder => "L Shoulder",
            Joint::RElbow => "R Elbow",
            Joint::LElbow => "L Elbow",
            Joint::RHand => "R Hand",
            Joint::LHand => "L Hand",
            Joint::Torso => "Torso",
            Joint::RHip => "R Hip",
            Joint::LHip => "L Hip",
            Joint::RKnee => "R Knee",
            Joint::LKnee => "L Knee",
            Joint::RFoot => "R Foot",
            Joint::LFoot => "L Foot",
        }
    }

    /// The same joint on the other side of the body (itself for midline joints).
    pub const fn mirror(self) -> Joint {
        match self {
            Joint::RShoulder => Joint::LShoulder,
            Joint::LShoulder => Joint::RShoulder,
            Joint::RElbow => Joint::LElbow,
            Joint::LElbow => Joint::RElbow,
            Joint::RHand => Joint::LHand,
            Joint::LHand => Joint::RHand,
            Joint::RHip => Joint::LHip,
            Joint::LHip => Joint::RHip,
            Joint::RKnee => Joint::LKnee,
            Joint::LKnee => Joint::RKnee,
            Joint::RFoot => Joint::LFoot,
            Joint::LFoot => Joint::RFoot,
            j => j,
        }
    }
}

/// The 14 bones of the ITOP skeleton as (parent, child), from the head down.
pub const BONES: [(Joint, Joint); JOINT_COUNT - 1] = [
    (Joint::Head, Joint::Neck),
    (Joint::Neck, Joint::RShoulder),
    (Joint::Neck, Joint::LShoulder),
    (Joint::RShoulder, Joint::RElbow),
    (Joint::LShoulder, Joint::LElbow),
    (Joint::RElbow, Joint::RHand),
    (Joint::LElbow, Joint::LHand),
    (Joint::Neck, Joint::Torso),
    (Joint::Torso, Joint::RHip),
    (Joint::Torso, Joint::LHip),
    (Joint::RHip, Joint::RKnee),
    (Joint::LHip, Joint::LKnee),
    (Joint::RKnee, Joint::RFoot),
    (Joint::LKnee, Joint::LFoot),
];

/// Joint positions of one skeleton: `[x, y, z]` millimetres per joint, in ITOP order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Joints(pub [[i16; 3]; JOINT_COUNT]);

const REF: usize = Joint::Torso as usize;
const OFFSETS: usize = (JOINT_COUNT - 1) * 3;
/// Longest packed block: 8 bytes of reference and widths plus 42 offsets of 16 bits.
const PACKED_MAX: usize = 8 + OFFSETS * 16 / 8;

/// Fewest two's-complement bits that hold `v` (0 for 0).
fn signed_width(v: i16) -> u32 {
    let magnitude = if v < 0 { !v } else { v };
    if v == 0 {
        0
    } else {
        16 - (magnitude as u16).leading_zeros() + 1
    }
}

impl Joints {
    /// Millimetres from metres, rounding to nearest and saturating at the `i16` range.
    pub fn from_metres(m: &[[f32; 3]; JOINT_COUNT]) -> Joints {
        let mut out = [[0i16; 3]; JOINT_COUNT];
        for (o, p) in out.iter_mut().zip(m) {
            for (oa, pa) in o.iter_mut().zip(p) {
                // `as` saturates and maps NaN to 0, which is what a wire value needs.
                *oa = libm_round(pa * 1000.0) as i16;
            }
        }
        Joints(out)
    }

    /// Metres, as `f32`.
    pub fn to_metres(&self) -> [[f32; 3]; JOINT_COUNT] {
        let mut out = [[0f32; 3]; JOINT_COUNT];
        for (o, p) in out.iter_mut().zip(&self.0) {
            for (oa, pa) in o.iter_mut().zip(p) {
                *oa = f32::from(*pa) / 1000.0;
            }
        }
        out
    }

    /// Position of one joint in millimetres.
    pub fn get(&self, j: Joint) -> [i16; 3] {
        self.0[j.index()]
    }

    fn offsets(&self) -> impl Iterator<Item = (usize, i16)> + '_ {
        let r = self.0[REF];
        self.0
            .iter()
            .enumerate()
            .filter(|(j, _)| *j != REF)
            .flat_map(move |(_, p)| (0..3).map(move |a| (a, p[a].wrapping_sub(r[a]))))
    }

    /// Packs into `out`, returning the length used (at most 92 bytes).
    pub fn pack(&self, out: &mut [u8; PACKED_MAX]) -> usize {
        let r = self.0[REF];
        let mut widths = [0u32; 3];
        for (a, off) in self.offsets() {
            widths[a] = widths[a].max(signed_width(off));
        }
        out[0..2].copy_from_slice(&r[0].to_le_bytes());
        out[2..4].copy_from_slice(&r[1].to_le_bytes());
        out[4..6].copy_from_slice(&r[2].to_le_bytes());
        let w = (widths[0] | (widths[1] << 5) | (widths[2] << 10)) as u16;
        out[6..8].copy_from_slice(&w.to_le_bytes());

        let mut pos = 8;
        let mut acc: u32 = 0;
        let mut nbits: u32 = 0;
        for (a, off) in self.offsets() {
            let wa = widths[a];
            if wa == 0 {
                continue;
            }
            let field = (off as u16 as u32) & ((1u32 << wa) - 1);
            acc |= field << nbits;
            nbits += wa;
            while nbits >= 8 {
                out[pos] = acc as u8;
                pos += 1;
                acc >>= 8;
                nbits -= 8;
            }
        }
        if nbits > 0 {
            out[pos] = acc as u8;
            pos += 1;
        }
        pos
    }

    /// Unpacks a block written by [`Joints::pack`].
    ///
    /// Returns `None` if the widths, length, padding or canonical form are wrong.
    pub fn unpack(b: &[u8]) -> Option<Joints> {
        let head = b.first_chunk::<8>()?;
        let r = [
            i16::from_le_bytes([head[0], head[1]]),
            i16::from_le_bytes([head[2], head[3]]),
            i16::from_le_bytes([head[4], head[5]]),
        ];
        let w = u16::from_le_bytes([head[6], head[7]]);
        if w & 0x8000 != 0 {
            return None;
        }
        let widths = [
            u32::from(w & 31),
            u32::from((w >> 5) & 31),
            u32::from((w >> 10) & 31),
        ];
        if widths.iter().any(|&x| x > 16) {
            return None;
        }
        let bits = (widths[0] + widths[1] + widths[2]) as usize * (JOINT_COUNT - 1);
        if b.len() != 8 + bits.div_ceil(8) {
            return None;
        }
        let mut data = b.get(8..)?.iter();
        let mut acc: u32 = 0;
        let mut nbits: u32 = 0;
        let mut out = [[0i16; 3]; JOINT_COUNT];
        out[REF] = r;
        for (j, p) in out.iter_mut().enumerate() {
            if j == REF {
                continue;
            }
            for (a, pa) in p.iter_mut().enumerate() {
                let wa = widths[a];
                let off = if wa == 0 {
                    0i16
                } else {
                    while nbits < wa {
                        acc |= u32::from(*data.next()?) << nbits;
                        nbits += 8;
                    }
                    let field = acc & ((1u32 << wa) - 1);
                    acc >>= wa;
                    nbits -= wa;
                    // Sign-extend the w-bit field.
                    let shift = 32 - wa;
                    (((field << shift) as i32) >> shift) as i16
                };
                *pa = r[a].wrapping_add(off);
            }
        }
        if acc != 0 {
            return None; // non-zero padding
        }
        let joints = Joints(out);
        let mut canonical = [0u32; 3];
        for (a, off) in joints.offsets() {
            canonical[a] = canonical[a].max(signed_width(off));
        }
        (canonical == widths).then_some(joints)
    }
}

/// Round half away from zero without `std` (f32::round is not in core on older toolchains).
fn libm_round(x: f32) -> f32 {
    let t = x as i64 as f32; // truncation; saturates, NaN -> 0
    let d = x - t;
    if d >= 0.5 {
        t + 1.0
    } else if d <= -0.5 {
        t - 1.0
    } else {
        t
    }
}

impl Serialize for Joints {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut buf = [0u8; PACKED_MAX];
        let n = self.pack(&mut buf);
        s.serialize_bytes(&buf[..n])
    }
}

impl<'de> Deserialize<'de> for Joints {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl Visitor<'_> for V {
            type Value = Joints;
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str("a packed joint block")
            }
            fn visit_bytes<E: de::Error>(self, v: &[u8]) -> Result<Joints, E> {
                Joints::unpack(v).ok_or_else(|| E::custom("bad packed joint block"))
            }
        }
        d.deserialize_bytes(V)
    }
}

impl MaxSize for Joints {
    // One varint length byte (the block is never longer than 127) plus the block.
    const POSTCARD_MAX_SIZE: usize = 1 + PACKED_MAX;
}

/// Which joints were seen: bit `j` set means joint `j` (ITOP order) was visible.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct VisibilityMask(u16);

impl VisibilityMask {
    /// Every joint visible.
    pub const ALL: VisibilityMask = VisibilityMask((1 << JOINT_COUNT) - 1);
    /// No joint visible.
    pub const NONE: VisibilityMask = VisibilityMask(0);

    /// A mask from raw bits; `None` if bits beyond joint 14 are set.
    pub const fn from_bits(bits: u16) -> Option<VisibilityMask> {
        if bits >> JOINT_COUNT == 0 {
            Some(VisibilityMask(bits))
        } else {
            None
        }
    }

    /// A mask from one flag per joint.
    pub fn from_flags(flags: &[bool; JOINT_COUNT]) -> VisibilityMask {
        VisibilityMask(
            flags
                .iter()
                .enumerate()
                .fold(0u16, |m, (j, &v)| m | (u16::from(v) << j)),
        )
    }

    /// The raw bits.
    pub const fn bits(self) -> u16 {
        self.0
    }

    /// Whether joint `j` is visible.
    pub const fn is_visible(self, j: Joint) -> bool {
        self.0 & (1 << j as u16) != 0
    }

    /// Number of visible joints.
    pub const fn count(self) -> u32 {
        self.0.count_ones()
    }
}

impl Serialize for VisibilityMask {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        // Two fixed bytes: a 15-bit varint would take three.
        let mut t = s.serialize_tuple(2)?;
        for b in self.0.to_le_bytes() {
            t.serialize_element(&b)?;
        }
        t.end()
    }
}

impl<'de> Deserialize<'de> for VisibilityMask {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = VisibilityMask;
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str("two bytes of visibility mask")
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<VisibilityMask, A::Error> {
                let lo: u8 = seq
                    .next_element()?
                    .ok_or_else(|| de::Error::invalid_length(0, &self))?;
                let hi: u8 = seq
                    .next_element()?
                    .ok_or_else(|| de::Error::invalid_length(1, &self))?;
                VisibilityMask::from_bits(u16::from_le_bytes([lo, hi]))
                    .ok_or_else(|| de::Error::custom("visibility bits beyond joint 14"))
            }
        }
        d.deserialize_tuple(2, V)
    }
}

impl MaxSize for VisibilityMask {
    const POSTCARD_MAX_SIZE: usize = 2;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn widths() {
        assert_eq!(signed_width(0), 0);
        assert_eq!(signed_width(-1), 1);
        assert_eq!(signed_width(1), 2);
        assert_eq!(signed_width(-2), 2);
        assert_eq!(signed_width(1023), 11);
        assert_eq!(signed_width(-1024), 11);
        assert_eq!(signed_width(1024), 12);
        assert_eq!(signed_width(i16::MAX), 16);
        assert_eq!(signed_width(i16::MIN), 16);
    }

    #[test]
    fn extreme_values_round_trip() {
        let mut j = Joints([[i16::MAX; 3]; JOINT_COUNT]);
        j.0[3] = [i16::MIN, 0, -1];
        j.0[REF] = [i16::MIN, i16::MAX, 0];
        let mut buf = [0u8; PACKED_MAX];
        let n = j.pack(&mut buf);
        assert_eq!(Joints::unpack(&buf[..n]), Some(j));
        assert!(n <= PACKED_MAX);
    }

    #[test]
    fn all_equal_packs_to_the_reference_only() {
        let j = Joints([[5, -7, 3000]; JOINT_COUNT]);
        let mut buf = [0u8; PACKED_MAX];
        let n = j.pack(&mut buf);
        assert_eq!(&buf[..n], &[5, 0, 0xf9, 0xff, 0xb8, 0x0b, 0, 0]);
        assert_eq!(Joints::unpack(&buf[..n]), Some(j));
    }

    #[test]
    fn non_canonical_width_is_rejected() {
        let j = Joints([[5, -7, 3000]; JOINT_COUNT]);
        let mut buf = [0u8; PACKED_MAX];
        let n = j.pack(&mut buf);
        // Claim wx = 4 with all-zero fields: same values, non-minimal width.
        let mut b = [0u8; 8 + 7];
        b[..n].copy_from_slice(&buf[..n]);
        b[6] = 4;
        assert_eq!(Joints::unpack(&b), None);
    }

    #[test]
    fn rounding_from_metres() {
        let mut m = [[0f32; 3]; JOINT_COUNT];
        m[0] = [0.0004, -0.0005, 1.2346];
        m[1] = [f32::NAN, 1e9, -1e9];
        let j = Joints::from_metres(&m);
        assert_eq!(j.0[0], [0, -1, 1235]);
        assert_eq!(j.0[1], [0, i16::MAX, i16::MIN]);
    }

    #[test]
    fn mask() {
        assert_eq!(VisibilityMask::from_bits(0x8000), None);
        assert_eq!(VisibilityMask::ALL.count(), 15);
        let mut f = [false; JOINT_COUNT];
        f[Joint::LHand.index()] = true;
        let m = VisibilityMask::from_flags(&f);
        assert!(m.is_visible(Joint::LHand) && !m.is_visible(Joint::RHand));
        for j in Joint::ALL {
            assert_eq!(j.mirror().mirror(), j);
            assert_eq!(Joint::from_index(j.index()), Some(j));
        }
    }
}
