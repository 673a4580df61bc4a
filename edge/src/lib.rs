//! The ceiling unit: everything that runs on the ARM board wired to the Xtion.
//!
//! The edge crate owns the path from the sensor to the wire, in this order:
//!
//! ```text
//! depth source (Xtion over USB | OpenNI2 | replay) -> frame -> people finding
//!     -> pose model (quantised REF, or RTW) -> skeletons -> sealed uplink frames (UDP)
//! ```
//!
//! Hardware access sits behind small traits (`UsbTransport`, `DepthSource`) so the same driver
//! runs on `rusb` and on the loopback simulator in `tools`. The model code lives here too, so the
//! unit runs exactly the code that training and evaluation in `tools` exercise. The wire format
//! itself belongs to the `protocol` crate; this crate never depends on `tools` or `host`.
//!
//! Modules along that path: [`source`] (the `DepthSource` trait, recordings and replays, the
//! OpenNI2 backend behind the `openni2` feature), [`ps1080`] (the Xtion driver over
//! `UsbTransport`, with `rusb` for real hardware), [`image`] (the one pinhole `Camera`, the
//! `DepthImage` in metres every later stage reads, its `IntegralImage`), [`people`]
//! (background, foreground, one `Region` per person), [`model`] and [`baseline`] behind [`pose_model`] (the REF network or the
//! random tree walk), [`skeletons`] (one frame's people to a `Skeletons` message), [`session`]
//! (the unit's side of the conversation with the host, sans I/O, sealing in the boot epoch
//! that [`epoch`] persists), [`uplink`] (its socket) and [`pipeline`] (capture thread,
//! drop-oldest [`queue`], the I/O shell around the session); [`config`] is the unit's TOML
//! file.

pub mod baseline;
pub mod config;
pub mod epoch;
pub mod image;
pub mod model;
pub mod people;
pub mod pipeline;
pub mod pose_model;
pub mod ps1080;
pub mod queue;
pub mod session;
pub mod skeletons;
pub mod source;
pub mod uplink;
