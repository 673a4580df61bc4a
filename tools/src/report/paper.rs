//! The paper's published figures (Haque et al., ECCV 2016) that the report puts next to the
//! measured ones. They are on **real ITOP**, a different data set from the synthetic benchmark.
//!
//! Rows of the part tables are in `crate::eval::metric::PartScores` order: Head, Neck,
//! Shoulders, Elbows, Hands, Torso, Hips, Knees, Feet, Upper Body, Lower Body, Full Body.

use edge::model::config::Feedback;

use super::manifest::{PaperMethod, ViewKey};
use crate::baseline::cli::{paper_rows, Method, ViewArg};
use crate::eval::metric::{PAPER_REF_SIDE, PAPER_REF_TOP};

/// Table 1 of the paper ("Detection rates of body parts using a 10 cm threshold"), the ITOP
/// front-view and top-view columns of a method. RTW, RF and REF ("Ours") are the tables the
/// baseline and eval commands already carry; IEF's columns are here.
pub fn table1(method: PaperMethod, view: ViewKey) -> [f64; 12] {
    match (method, view) {
        (PaperMethod::Rtw, v) => paper_rows(Method::Rtw, view_arg(v)),
        (PaperMethod::Rf, v) => paper_rows(Method::Rf, view_arg(v)),
        (PaperMethod::Ref, ViewKey::Front) => PAPER_REF_SIDE,
        (PaperMethod::Ref, ViewKey::Top) => PAPER_REF_TOP,
        // Table 1, "IEF" under "ITOP (front-view)".
        (PaperMethod::Ief, ViewKey::Front) => [
            96.2, 85.2, 77.2, 45.4, 30.9, 84.7, 83.5, 81.8, 80.9, 61.0, 82.1, 71.0,
        ],
        // Table 1, "IEF" under "ITOP (top-view)".
        (PaperMethod::Ief, ViewKey::Top) => [
            83.8, 50.0, 67.3, 40.2, 39.0, 30.5, 38.9, 54.0, 62.4, 51.7, 53.3, 51.2,
        ],
    }
}

fn view_arg(v: ViewKey) -> ViewArg {
    match v {
        ViewKey::Front => ViewArg::Side,
        ViewKey::Top => ViewArg::Top,
    }
}

/// The rows of the transfer table (Table 2, "Detection rate for the viewpoint transfer task":
/// train on front views, test on top views), as indices into the part rows.
pub const TRANSFER_ROWS: [usize; 5] = [0, 1, 5, 9, 11];

/// Table 2's figures of a method, in [`TRANSFER_ROWS`] order (Head, Neck, Torso, Upper Body,
/// Full Body).
pub fn transfer(method: PaperMethod) -> [f64; 5] {
    match method {
        PaperMethod::Rtw => [1.5, 8.1, 3.9, 2.2, 2.0],
        PaperMethod::Rf => [48.1, 5.9, 4.7, 19.7, 10.8],
        PaperMethod::Ief => [47.9, 39.0, 41.9, 23.9, 17.4],
        PaperMethod::Ref => [55.6, 40.9, 35.0, 29.4, 20.4],
    }
}

/// The rows of the feedback ablation (Table 3, "Detection rate of our model with different
/// feedback mechanisms"), as indices into the part rows: Head, Hands, Upper Body, Full Body.
pub const FEEDBACK_ROWS: [usize; 4] = [0, 4, 9, 11];

/// Table 3's figures of a feedback mechanism and view, in [`FEEDBACK_ROWS`] order.
pub fn feedback(f: Feedback, view: ViewKey) -> [f64; 4] {
    match (f, view) {
        (Feedback::Direct, ViewKey::Front) => [27.8, 1.3, 15.0, 21.8],
        (Feedback::Direct, ViewKey::Top) => [32.1, 1.8, 17.8, 23.8],
        (Feedback::Iterative, ViewKey::Front) => [96.2, 30.9, 61.0, 71.0],
        (Feedback::Iterative, ViewKey::Top) => [83.8, 39.0, 51.7, 51.2],
        (Feedback::Recurrent, ViewKey::Front) => [98.1, 68.7, 84.0, 77.4],
        (Feedback::Recurrent, ViewKey::Top) => [98.1, 85.5, 91.4, 75.5],
    }
}

/// The paper's runtimes (Section 5, "Runtime Analysis"), milliseconds per frame: REF 1.7 s
/// (10 iterations, forward pass only), RTW 0.1 s; the other methods' are not stated. Their
/// hardware and implementation are not ours.
pub fn ms_per_frame(method: PaperMethod) -> Option<f64> {
    match method {
        PaperMethod::Ref => Some(1700.0),
        PaperMethod::Rtw => Some(100.0),
        PaperMethod::Rf | PaperMethod::Ief => None,
    }
}

/// The label of a paper column.
pub fn name(method: PaperMethod) -> &'static str {
    match method {
        PaperMethod::Rtw => "RTW",
        PaperMethod::Rf => "RF",
        PaperMethod::Ief => "IEF",
        PaperMethod::Ref => "REF",
    }
}
