//! A short ContactNet training run on a grasp set, into a folder that `resume` would continue:
//! one epoch of the `default` preset on at most 256 grasps.
//!
//! ```text
//! cargo run --release -p grasptta-train --example train_contactnet -- data/grasps /tmp/contactnet
//! ```
//! The folder gets checkpoint.safetensors, weights.safetensors + config.json (the network, for
//! `grasptta generate --contactnet`), log.csv and curves.png.

use std::path::PathBuf;

use candle_core::Device;
use grasptta_dataset::shards::HandRef;
use grasptta_pointnet::training::Schedule;
use grasptta_pointnet::ObjectFrame;
use grasptta_train::{train, LogRow, Preset, Progress, RunOptions};

/// One line per epoch on stderr.
struct Lines;

impl Progress for Lines {
    fn epoch(&mut self, _row: &LogRow, line: &str) {
        eprintln!("{line}");
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let usage = "usage: train_contactnet SET OUT";
    let data = PathBuf::from(args.next().ok_or(usage)?);
    let out = PathBuf::from(args.next().ok_or(usage)?);
    let model = grasptta_mano::format::load_hand(None)?;
    let preset = Preset::named("default")?;
    let options = RunOptions {
        net: "contactnet".into(),
        preset: preset.name.into(),
        cvae: None,
        contactnet: Some(preset.contactnet.clone()),
        points: preset.points,
        batch: preset.batch,
        schedule: Schedule {
            epochs: 1,
            ..preset.schedule.clone()
        },
        objective: None,
        pose_noise: 0.0,
        seed: 0,
        limit: Some(256),
        data: vec![data],
        hand: HandRef::of(&model)?,
        frame: ObjectFrame::Canonical,
        init: None,
        prior_codes: None,
    };
    let summary = train(&options, &model, &out, false, &Device::Cpu, &mut Lines)?;
    let last = summary.log.last().ok_or("no epoch ran")?;
    let values: Vec<String> = last.values.iter().map(|(name, v)| format!("{name} {v:.4}")).collect();
    println!(
        "{} epoch(s) in {:.1} s; last: {} -> {}",
        summary.epochs_done,
        summary.seconds,
        values.join(", "),
        out.display()
    );
    Ok(())
}
