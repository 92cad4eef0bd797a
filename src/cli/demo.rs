//! `dlo demo`: the README's main job. Simulates a small two-wire 50 cm dataset (once), trains
//! the paper's MLP with zero-motion augmentation on it (once), evaluates it against the
//! no-motion baseline on the test split and writes a recording of the evaluation.

use std::collections::BTreeMap;

use anyhow::Result;

use super::Globals;
use super::learn::{EvalArgs, TrainArgs, eval_cmd, train_cmd};
use super::sim::{GenerateArgs, dataset_generate, print_info};
use crate::dataset::{Split, registry};
use crate::model::ModelKind;
use crate::robot::Rig;
use crate::sim::generate::{GeneratorSpec, default_name};
use crate::sim::preset;
use crate::train::{Augment, checkpoint};

/// Fraction of the paper's dataset size the demo simulates.
const SCALE: f64 = 0.1;

pub fn demo(g: &Globals, rig: &Rig) -> Result<()> {
    let jobs = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(2);
    let args = GenerateArgs {
        presets: vec!["two-wire-50".into()],
        overrides: BTreeMap::new(),
        scale: SCALE,
        seed: 0,
        out: None,
        jobs,
        force: false,
        quiet: false,
    };
    let spec = GeneratorSpec::new(
        preset("two-wire-50").map_err(anyhow::Error::msg)?,
        BTreeMap::new(),
        SCALE,
        0,
    )
    .map_err(anyhow::Error::msg)?;
    let name = default_name(&spec, "two-wire-50");
    let dir = registry::datasets_dir(&g.runs).join(&name);
    println!("== 1/3 dataset");
    if dir.exists() {
        println!(
            "{} exists; showing it (remove it to simulate again)",
            dir.display()
        );
    } else {
        dataset_generate(g, rig, &args)?;
    }
    print_info(&dir)?;

    println!("\n== 2/3 training an MLP with zero-motion augmentation");
    let ckpt = g.runs.join("checkpoints").join(format!("{name}-demo-mlp"));
    if ckpt.join(checkpoint::MANIFEST).exists() {
        println!(
            "{} exists; using it (remove it to train again)",
            ckpt.display()
        );
    } else {
        train_cmd(
            g,
            &TrainArgs {
                dataset: dir.display().to_string(),
                model: ModelKind::Mlp,
                rotation: None,
                move_: None,
                cable: None,
                augment: Augment::ZeroMotion,
                epochs: 100,
                patience: 10,
                batch_size: 128,
                learning_rate: 5e-4,
                seed: 0,
                train_fraction: 1.0,
                time_limit_s: Some(120.0),
                init_from: None,
                out: Some(ckpt.clone()),
                quiet: false,
                precision: Default::default(),
                record_samples: 0,
                rrd: None,
            },
        )?;
    }

    println!("\n== 3/3 evaluation on the test split");
    let eval = |checkpoint: Option<std::path::PathBuf>| {
        let no_motion = checkpoint.is_none();
        let rrd = checkpoint.as_ref().map(|_| (None, None));
        eval_cmd(
            g,
            &EvalArgs {
                checkpoint,
                no_motion,
                dataset: dir.display().to_string(),
                split: Split::Test,
                scale_to_length: None,
                out: None,
                json: false,
                rrd,
            },
        )
    };
    let mlp = eval(Some(ckpt.clone()))?;
    let none = eval(None)?;
    println!(
        "\nThe MLP's median L3 error is {:.2} cm against {:.2} cm for predicting no motion (relative error {:.1} %).",
        mlp.l3_cm.median,
        none.l3_cm.median,
        100.0 * mlp.rel.median
    );
    println!("This is a 10 % dataset; `dlo dataset generate` makes the full-size ones. Next:");
    println!(
        "  cargo run --release                      the terminal workbench (datasets, checkpoints, sweeps)"
    );
    println!(
        "  rerun {}/eval/{}-test/eval.rrd   best, median and worst test samples with both arms",
        ckpt.display(),
        name
    );
    Ok(())
}
