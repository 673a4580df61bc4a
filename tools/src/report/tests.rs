//! Tests of `tools report`: the whole command on a tiny generated ITOP benchmark with tiny
//! baselines trained from recipes and untrained REF-family weights; resuming; the errors of a
//! missing model; and the exact Markdown of Table 1 from known figures.

use std::path::{Path, PathBuf};

use candle_core::Device;
use candle_nn::VarMap;
use edge::model::config::{Config, Feedback, InputKind};
use edge::model::ref_net::RefNet;
use edge::model::weights::{self, ModelMeta};

use super::manifest::{Kind, Manifest, MethodSpec, PaperMethod, ViewKey, ViewSpec};
use super::render::{self, MethodOut, ModelOut, Speed, Training};
use super::run::report;
use super::ReportArgs;
use crate::dataset::generate::{Generator, SetSpec};
use crate::dataset::itop::{write_set, WriteOptions};
use crate::dataset::Split;
use crate::eval::run::EvalReport;
use crate::train::init::seeded_var_builder;
use crate::world::camera::View;

fn write_synthetic(dir: &Path, view: View, split: Split, frames: usize, seed: u64) {
    let g = Generator::new(SetSpec::new(view, split, frames, seed)).unwrap();
    let f = g.batch(0..frames as u64).unwrap();
    write_set(dir, view, split, &f, WriteOptions::default()).unwrap();
}

/// Untrained weights of `feedback` at `base` (`base.json` + `base.safetensors`).
fn untrained(base: &Path, feedback: Feedback, view: &str) {
    untrained_input(base, feedback, InputKind::Glimpse, view);
}

fn untrained_input(base: &Path, feedback: Feedback, input: InputKind, view: &str) {
    let mut cfg = Config::edge();
    cfg.feedback = feedback;
    cfg.input = input;
    cfg.iterations = 3;
    let vars = VarMap::new();
    RefNet::new(&cfg, seeded_var_builder(&vars, 7, &Device::Cpu)).unwrap();
    let meta = ModelMeta {
        config: cfg,
        mean_pose: [[0.0; 3]; 15],
        view: view.into(),
        command: format!("test --view {view} --batch 4 --data tiny --steps 30 (step 30)"),
    };
    weights::save(base, &vars, &meta).unwrap();
}

fn manifest(dir: &Path) -> String {
    let d = dir.display();
    format!(
        r#"
[benchmark]
name = "tiny"
note = "A test set of a few frames."

[report]
notes = "{d}/notes.md"
machine = "the test machine"

[methods.rtw]
label = "RTW"
kind = "rtw"
paper = "rtw"
[methods.rtw.front.train]
data = "{d}/train"
candidates = 20
samples = 20
min_leaf = 20
clusters = 4
steps = 20
[methods.rtw.top.train]
data = "{d}/train"
candidates = 20
samples = 20
min_leaf = 20
clusters = 4
steps = 20

[methods.rf]
label = "RF"
kind = "rf"
paper = "rf"
[methods.rf.top.train]
data = "{d}/train"
trees = 1
candidates = 20
samples = 10
max_depth = 8

[methods.direct]
label = "direct"
kind = "ref"
table1 = false
transfer = false
[methods.direct.top]
weights = "{d}/direct-top"
note = "untrained"

[methods.ief]
label = "IEF"
kind = "ref"
paper = "ief"
[methods.ief.top]
weights = "{d}/ief-top"

[methods.ref]
label = "REF"
kind = "ref"
paper = "ref"
[methods.ref.front]
weights = "{d}/does-not-exist"
[methods.ref.front.train]
data = "{d}/train"
steps = 1
batch = 2
checkpoint_every = 1
[methods.ref.top]
weights = "{d}/ref-top"

[methods.hm]
label = "REF heatmap"
kind = "ref"
table1 = false
transfer = false
[methods.hm.top]
weights = "{d}/hm-top"
"#
    )
}

fn args(dir: &Path) -> ReportArgs {
    ReportArgs {
        manifest: dir.join("report.toml"),
        data: Some(dir.join("test")),
        work: dir.join("work"),
        out: dir.join("docs/results.md"),
        figures: dir.join("docs/report"),
        limit: Some(6),
        speed_frames: 3,
        fresh: false,
    }
}

/// The cells of the Markdown row starting with `| {name} |` in the section after `heading`.
fn row<'a>(doc: &'a str, heading: &str, name: &str) -> Vec<&'a str> {
    let section = doc
        .split(heading)
        .nth(1)
        .unwrap_or_else(|| panic!("{heading}"));
    let line = section
        .lines()
        .find(|l| l.starts_with(&format!("| {name} |")))
        .unwrap_or_else(|| panic!("{heading}: no row {name}"));
    line.trim_matches('|').split(" | ").map(str::trim).collect()
}

#[test]
fn the_report_trains_scores_and_writes_the_tables_and_figures() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    for view in [View::Side, View::Top] {
        write_synthetic(&dir.join("train"), view, Split::Train, 30, 5);
        write_synthetic(&dir.join("test"), view, Split::Test, 12, 6);
    }
    untrained(&dir.join("direct-top"), Feedback::Direct, "top");
    untrained(&dir.join("ief-top"), Feedback::Iterative, "top");
    untrained(&dir.join("ref-top"), Feedback::Recurrent, "top");
    untrained_input(
        &dir.join("hm-top"),
        Feedback::Recurrent,
        InputKind::Heatmap,
        "top",
    );
    std::fs::write(dir.join("notes.md"), "## Notes\n\nKept *verbatim*.\n").unwrap();
    std::fs::write(dir.join("report.toml"), manifest(dir)).unwrap();

    let a = args(dir);
    let doc = report(&a).unwrap();
    assert_eq!(std::fs::read_to_string(&a.out).unwrap(), doc);

    // Table 1, both views: the columns, the 12 part rows, error, speed, frames.
    for heading in ["## Table 1: front view", "## Table 1: top view"] {
        let h = row(&doc, heading, "Body Part");
        assert_eq!(
            h,
            [
                "Body Part",
                "RTW",
                "RTW, paper (real ITOP)",
                "RF",
                "RF, paper (real ITOP)",
                "IEF",
                "IEF, paper (real ITOP)",
                "REF",
                "REF, paper (real ITOP)"
            ],
            "{heading}"
        );
        for name in [
            "Head",
            "Neck",
            "Shoulders",
            "Elbows",
            "Hands",
            "Torso",
            "Hips",
            "Knees",
            "Feet",
            "**Upper Body**",
            "**Lower Body**",
            "**Full Body**",
            "mean joint error (cm)",
            "ms per frame, 1 thread",
            "frames scored",
        ] {
            assert_eq!(row(&doc, heading, name).len(), h.len(), "{heading} {name}");
        }
        assert_eq!(row(&doc, heading, "frames scored")[1], "6");
    }
    // No IEF or RF front model: the cells say so; the paper's figures are still there.
    let full = row(&doc, "## Table 1: front view", "**Full Body**");
    assert_eq!(full[3], "not trained");
    assert_eq!(full[4], "65.8");
    assert_eq!(full[5], "not trained");
    assert_eq!(full[6], "71.0");
    // Every measured figure is the evaluation's: RTW top's Full Body and mean error.
    let rtw_top = super::run::cached_eval(&dir.join("work/eval/rtw-top-on-top")).unwrap();
    let full = row(&doc, "## Table 1: top view", "**Full Body**");
    assert_eq!(full[1], format!("{:.1}", rtw_top.rows[11]));
    assert_eq!(full[2], "68.2");
    let err = row(&doc, "## Table 1: top view", "mean joint error (cm)");
    assert_eq!(
        err[1],
        format!("{:.1}", rtw_top.error_per_iteration[1] * 100.0)
    );
    let speed = row(&doc, "## Table 1: top view", "ms per frame, 1 thread");
    assert!(speed[1].parse::<f64>().unwrap() > 0.0, "{speed:?}");
    assert_eq!(speed[8], "1700.0");

    // Transfer: RTW and REF have front models and were scored on the top set.
    let t = row(&doc, "## Viewpoint transfer", "Head");
    assert_eq!(t[0], "Head");
    assert_ne!(t[1], "not trained");
    assert_eq!(t[2], "1.5");
    assert_eq!(t[3], "not trained");
    assert!(dir.join("work/eval/ref-side-on-top/results.json").exists());
    // The ablation: feedback read from the models, budgets differ, so it says so.
    let abl = doc.split("## Feedback ablation").nth(1).unwrap();
    let top_direct = abl
        .lines()
        .find(|l| l.starts_with("| top | direct |"))
        .unwrap();
    assert!(
        top_direct.contains("| direct | glimpse | no |")
            || top_direct.contains("| direct | glimpse | yes |"),
        "{top_direct}"
    );
    // The heatmap row: its input, no spatial transformer, and no paper figures (the paper
    // compares the inputs only in a figure).
    let top_hm = abl
        .lines()
        .find(|l| l.starts_with("| top | REF heatmap |"))
        .unwrap();
    assert!(
        top_hm.starts_with("| top | REF heatmap | recurrent (REF) | heatmap | – |")
            && top_hm.ends_with("| – | – | – | – |"),
        "{top_hm}"
    );
    assert!(
        top_direct.contains("30 steps x batch 4 = 120 samples"),
        "{top_direct}"
    );
    // IEF has no front view in the manifest: no front row (not a row of "not trained").
    assert!(!abl.contains("| front | IEF |"), "{abl}");
    assert!(abl.contains("| top | IEF |"), "{abl}");
    let front_ref = abl
        .lines()
        .find(|l| l.starts_with("| front | REF |"))
        .unwrap();
    assert!(front_ref.contains("recurrent (REF)"), "{front_ref}");
    assert!(
        front_ref.contains("1 steps x batch 2 = 2 samples"),
        "{front_ref}"
    );
    assert!(abl.contains("**Not a matched comparison:**"));
    // Training: the recipes were trained by this run, the given weights were not.
    let tr = doc.split("## Benchmarks").nth(1).unwrap();
    assert!(tr.contains("| RTW | top | "), "{tr}");
    assert_eq!(tr.matches("trained by this command").count(), 4, "{tr}");
    assert_eq!(tr.matches("given (trained elsewhere)").count(), 4, "{tr}");
    assert!(doc.contains("the test machine"));
    // Figures exist and are linked relative to the document.
    for f in [
        "pckh-front.png",
        "pckh-top.png",
        "pckh-transfer.png",
        "error-vs-iteration-front.png",
        "error-vs-iteration-top.png",
    ] {
        let p = dir.join("docs/report").join(f);
        assert!(
            std::fs::metadata(&p).unwrap().len() > 1000,
            "{}",
            p.display()
        );
        assert!(doc.contains(&format!("(report/{f})")), "{f}");
    }
    assert!(!doc.contains("evaluations were reused"));
    // Notes verbatim at the end.
    assert!(doc.trim_end().ends_with("## Notes\n\nKept *verbatim*."));

    // A second run reuses the trained models and the evaluations: same tables.
    let again = report(&a).unwrap();
    assert!(
        again.contains("10 of the 10 evaluations were reused"),
        "{again}"
    );
    let tr = again.split("## Benchmarks").nth(1).unwrap();
    assert_eq!(tr.matches("trained by this command").count(), 0, "{tr}");
    assert_eq!(
        tr.matches("reused from the work directory").count(),
        4,
        "{tr}"
    );
    for heading in ["## Table 1: front view", "## Table 1: top view"] {
        assert_eq!(
            row(&again, heading, "**Full Body**"),
            row(&doc, heading, "**Full Body**")
        );
    }

    // A recipe that no longer matches the trained model is refused, naming the table.
    let changed = manifest(dir).replacen("clusters = 4", "clusters = 5", 1);
    std::fs::write(dir.join("report.toml"), changed).unwrap();
    let e = format!("{:#}", report(&a).unwrap_err());
    assert!(e.contains("[methods.rtw.front]"), "{e}");
    assert!(e.contains("remove it or use another --work"), "{e}");
}

#[test]
fn missing_weights_without_a_recipe_and_bad_recipes_are_errors_naming_them() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let write = |text: &str| {
        std::fs::write(dir.join("report.toml"), text).unwrap();
        format!("{:#}", report(&args(dir)).unwrap_err())
    };
    let missing = dir.join("nowhere/edge-top");
    let e = write(&format!(
        "[methods.ref]\nlabel = \"REF\"\nkind = \"ref\"\n[methods.ref.top]\nweights = \"{}\"\n",
        missing.display()
    ));
    assert!(e.contains("[methods.ref.top]"), "{e}");
    assert!(
        e.contains(&format!("weights {} not found", missing.display())),
        "{e}"
    );
    assert!(e.contains("no [methods.ref.top.train] recipe"), "{e}");
    let e = write(
        "[methods.rf]\nlabel = \"RF\"\nkind = \"rf\"\n[methods.rf.top.train]\ndata = \"x\"\n\
         tress = 3\n",
    );
    assert!(e.contains("[methods.rf.top.train]"), "{e}");
    assert!(e.contains("--tress"), "{e}");
    let e = write("[methods.rf]\nlabel = \"RF\"\nkind = \"rf\"\npaper = \"shotton\"\n");
    assert!(e.contains("[methods.rf]: unknown variant `shotton`"), "{e}");
    // The manifest file itself.
    let mut a = args(dir);
    a.manifest = dir.join("none.toml");
    let e = format!("{:#}", report(&a).unwrap_err());
    assert!(e.contains("none.toml"), "{e}");
}

fn known(rows: [f64; 12], err_m: f64, frames: usize) -> EvalReport {
    EvalReport {
        frames,
        threshold: 0.1,
        joints: vec![0.0; 15],
        rows: rows.to_vec(),
        error_per_iteration: vec![0.35, err_m],
        map_per_iteration: vec![5.0, rows[11]],
        pckh: vec![],
        precision_curve: vec![],
        seconds: 0.0,
    }
}

fn method(id: &str, label: &str, kind: Kind, paper: Option<PaperMethod>) -> MethodSpec {
    MethodSpec {
        id: id.into(),
        label: label.into(),
        kind,
        paper,
        table1: true,
        ablation: false,
        transfer: true,
        views: [None, None],
    }
}

#[test]
fn table1_renders_known_figures_in_the_papers_layout() {
    let rows = [
        71.7, 42.1, 28.9, 5.5, 4.0, 30.1, 11.1, 4.2, 3.0, 23.8, 9.5, 17.24,
    ];
    let model = ModelOut {
        model: "models/edge-top".into(),
        training: Training::Given { command: None },
        note: None,
        own: known(rows, 0.2404, 2648),
        transfer: None,
        speed: Some(Speed {
            ms_per_frame: 63.449,
            frames: 20,
        }),
        ref_info: None,
    };
    let mut spec = method("ref", "REF", Kind::Ref, Some(PaperMethod::Ref));
    spec.views[ViewKey::Top.index()] = Some(ViewSpec {
        weights: Some(PathBuf::from("models/edge-top")),
        train: None,
        note: None,
        path: "methods.ref.top".into(),
    });
    let methods = [
        MethodOut {
            spec: method("rtw", "RTW", Kind::Rtw, None),
            views: [None, None],
        },
        MethodOut {
            spec,
            views: [None, Some(model)],
        },
    ];
    let want = "\
| Body Part | RTW | REF | REF, paper (real ITOP) |
|---|---:|---:|---:|
| Head | not trained | 71.7 | 98.1 |
| Neck | not trained | 42.1 | 97.6 |
| Shoulders | not trained | 28.9 | 96.1 |
| Elbows | not trained | 5.5 | 86.2 |
| Hands | not trained | 4.0 | 85.5 |
| Torso | not trained | 30.1 | 72.9 |
| Hips | not trained | 11.1 | 61.2 |
| Knees | not trained | 4.2 | 51.6 |
| Feet | not trained | 3.0 | 51.5 |
| **Upper Body** | not trained | 23.8 | 91.4 |
| **Lower Body** | not trained | 9.5 | 54.7 |
| **Full Body** | not trained | 17.2 | 75.5 |
| mean joint error (cm) | not trained | 24.0 | – |
| ms per frame, 1 thread | not trained | 63.4 | 1700.0 |
| frames scored | not trained | 2648 | – |
";
    assert_eq!(render::table1(&methods, ViewKey::Top), want);
    // The front view of the same methods: nothing trained, the paper's front column.
    let front = render::table1(&methods, ViewKey::Front);
    assert!(
        front.contains("| Hands | not trained | not trained | 68.7 |"),
        "{front}"
    );
    // Manifest order is column order.
    let m = Manifest::parse(
        "[methods.b]\nlabel = \"B\"\nkind = \"rf\"\n[methods.a]\nlabel = \"A\"\nkind = \"rtw\"\n",
    )
    .unwrap();
    assert_eq!(m.methods[0].label, "B");
}

#[test]
fn the_committed_manifest_reads() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/report.toml");
    let m = Manifest::load(&path).unwrap();
    let ids: Vec<&str> = m.methods.iter().map(|x| x.id.as_str()).collect();
    assert_eq!(
        ids,
        [
            "rtw", "rf", "direct", "ief", "ref", "refgate", "ref10", "ref4600", "hm4600",
            "ref2050", "ief2050", "hm"
        ]
    );
    let direct = &m.methods[2];
    assert!(!direct.table1 && direct.ablation && !direct.transfer);
    // Every model the manifest names is committed (else the report would train or skip it).
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    for v in m.methods.iter().flat_map(|x| x.views.iter().flatten()) {
        if let Some(w) = &v.weights {
            let mut f = root.join(w).into_os_string();
            f.push(".safetensors");
            assert!(Path::new(&f).is_file(), "{}: {f:?} is missing", v.path);
        }
    }
    let notes = m.notes.as_ref().unwrap();
    assert!(Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join(notes)
        .is_file());
}
