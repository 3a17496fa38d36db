//! `sidefx perceive`: a camera encoder pretrained on the scene's true
//! state, for `sidefx train --camera-init`.

use crate::args::DeviceArg;
use crate::progress::Bars;
use anyhow::{Context, Result, bail};
use clap::Args;
use sidefx_critic::optim::OptimConfig;
use sidefx_critic::perception::{
    EncoderConfig, PretrainConfig, evaluate, pretrain, write_perceived,
};
use sidefx_critic::split::SplitConfig;
use sidefx_dataset::Dataset;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Args)]
pub struct PerceiveArgs {
    /// A dataset with `observation.environment_state` (`sidefx sim
    /// generate --environment-state`).
    #[arg(long)]
    pub data: PathBuf,
    /// Folder for `encoder.sfxe` (default `sidefx-encoder`); with
    /// --state-from, the dataset copy.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Judge this encoder (a folder or `encoder.sfxe`) on --data instead of
    /// training one: its validation episodes when --data is what it trained
    /// on, else every episode, every --stride frames.
    #[arg(long)]
    pub evaluate: Option<PathBuf>,
    /// Write --out, a copy of --data whose `observation.environment_state`
    /// is what this encoder reads from the cameras, every --stride frames
    /// (the frames between hold the last): a privileged critic trained on
    /// it (`train --privileged`) reads the scene as the cameras show it.
    #[arg(long, conflicts_with = "evaluate")]
    pub state_from: Option<PathBuf>,
    /// With --state-from: replace an existing --out.
    #[arg(long)]
    pub overwrite: bool,
    /// The critic's split, so its held-out episodes stay unseen: the same
    /// flags and defaults as `sidefx train`.
    #[arg(long, default_value_t = SplitConfig::default().held_out)]
    pub held_out: usize,
    #[arg(long, default_value_t = SplitConfig::default().val_fraction)]
    pub val_fraction: f64,
    #[arg(long, default_value_t = SplitConfig::default().seed)]
    pub split_seed: u64,
    /// Cameras read (the dataset's first ones).
    #[arg(long, default_value_t = EncoderConfig::default().cameras)]
    pub cameras: usize,
    /// Side the cameras are resized to, pixels.
    #[arg(long, default_value_t = EncoderConfig::default().image_size)]
    pub image_size: usize,
    /// Pixels per cell of the stem's grid (a power of two): the critic's
    /// camera tokens.
    #[arg(long, default_value_t = EncoderConfig::default().patch)]
    pub patch: usize,
    #[arg(long, default_value_t = EncoderConfig::default().hidden)]
    pub hidden: usize,
    /// Read the target from where each channel fires on the grid (a
    /// spatial soft-argmax) instead of every cell's token.
    #[arg(long)]
    pub keypoints: bool,
    /// Two coordinate channels (each pixel's column and row) beside the
    /// colours, as CoordConv.
    #[arg(long)]
    pub coords: bool,
    /// Match each colour's predicted object rows to its objects before the
    /// loss, as DETR matches its queries (a row is then "one of the red
    /// blocks", not "the n-th from the left"). With --evaluate: judge the
    /// encoder's rows so matched.
    #[arg(long = "match")]
    pub matching: bool,
    /// Frames between the frames trained on.
    #[arg(long, default_value_t = PretrainConfig::default().stride)]
    pub stride: usize,
    #[arg(long, default_value_t = PretrainConfig::default().batch_size)]
    pub batch: usize,
    #[arg(long, default_value_t = PretrainConfig::default().max_steps)]
    pub steps: usize,
    #[arg(long, default_value_t = PretrainConfig::default().eval_every)]
    pub eval_every: usize,
    #[arg(long, default_value_t = PretrainConfig::default().patience)]
    pub patience: usize,
    #[arg(long, default_value_t = PretrainConfig::default().min_steps)]
    pub min_steps: usize,
    #[arg(long, default_value_t = PretrainConfig::default().optim.lr)]
    pub lr: f64,
    #[arg(long, default_value_t = PretrainConfig::default().optim.warmup_steps)]
    pub warmup: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Threads (0 = all cores); the result does not depend on it.
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub device: DeviceArg,
}

pub fn run(a: PerceiveArgs) -> Result<ExitCode> {
    let ds = Dataset::open(&a.data).with_context(|| format!("opening {}", a.data.display()))?;
    if let Some(enc) = &a.state_from {
        let Some(out) = &a.out else {
            bail!("--state-from writes a dataset copy: name it with --out");
        };
        let bars = Bars::new();
        let s = write_perceived(
            &ds,
            enc,
            (a.stride, a.threads),
            (out, a.overwrite),
            &a.device.open()?,
            &bars,
        )?;
        bars.finish();
        if a.json {
            println!("{}", serde_json::to_string_pretty(&s)?);
        } else {
            println!(
                "wrote {}: {} episodes, the state read at {} frames, {} data files rewritten, in {:.0} s",
                s.out.display(),
                s.episodes,
                s.frames_read,
                s.data_files,
                s.seconds
            );
        }
        return Ok(ExitCode::SUCCESS);
    }
    if let Some(file) = &a.evaluate {
        let bars = Bars::new();
        let f = evaluate(&ds, file, (a.stride, a.matching), &a.device.open()?, &bars)?;
        bars.finish();
        if a.json {
            println!("{}", serde_json::to_string_pretty(&f)?);
            return Ok(ExitCode::SUCCESS);
        }
        println!(
            "{} frames: loss {:.4}; object centres {:.2} cm off (the training mean: {:.2} cm)",
            f.frames, f.loss, f.position_error_cm, f.position_error_mean_cm
        );
        println!("| colour | from the left | frames | error, cm | the mean's, cm |");
        println!("|---|---|---|---|---|");
        for r in &f.rows {
            println!(
                "| {} | {} | {} | {:.2} | {:.2} |",
                r.colour,
                r.rank + 1,
                r.frames,
                r.error_cm,
                r.mean_cm
            );
        }
        return Ok(ExitCode::SUCCESS);
    }
    let cfg = EncoderConfig {
        cameras: a.cameras,
        image_size: a.image_size,
        patch: a.patch,
        hidden: a.hidden,
        readout: match a.keypoints {
            true => sidefx_critic::perception::Readout::Keypoints,
            false => sidefx_critic::perception::Readout::Flatten,
        },
        coords: a.coords,
    };
    let base = PretrainConfig::default();
    let tc = PretrainConfig {
        split: SplitConfig {
            held_out: a.held_out,
            val_fraction: a.val_fraction,
            seed: a.split_seed,
        },
        stride: a.stride,
        batch_size: a.batch,
        max_steps: a.steps,
        eval_every: a.eval_every,
        patience: a.patience,
        min_steps: a.min_steps,
        optim: OptimConfig::new()
            .with_lr(a.lr)
            .with_warmup_steps(a.warmup)
            .with_total_steps(a.steps)
            .with_weight_decay(base.optim.weight_decay),
        seed: a.seed,
        threads: a.threads,
        matching: a.matching,
    };
    let bars = Bars::new();
    let out = a.out.unwrap_or_else(|| PathBuf::from("sidefx-encoder"));
    let s = pretrain(&ds, cfg, tc, &out, &a.device.open()?, &bars)?;
    bars.finish();
    if a.json {
        println!("{}", serde_json::to_string_pretty(&s)?);
    } else {
        println!(
            "trained {} steps in {:.0} s on {} frames ({} target numbers); best validation loss {:.4} at step {}",
            s.steps, s.seconds, s.train_frames, s.targets, s.figures.loss, s.best_step
        );
        println!(
            "  object centres on {} validation frames: {:.2} cm off (the training mean: {:.2} cm)",
            s.figures.frames, s.figures.position_error_cm, s.figures.position_error_mean_cm
        );
        println!("  encoder: {}", s.file.display());
        println!(
            "  use it: sidefx train --data {} --camera-init {} …",
            a.data.display(),
            out.display()
        );
    }
    Ok(ExitCode::SUCCESS)
}
