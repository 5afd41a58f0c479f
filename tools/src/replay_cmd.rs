//! `mrdome replay FILE`: a recorded session replayed through the real session and render path
//! (`mrdome_server::replay`), with what matched.

use std::path::PathBuf;

use anyhow::Context;
use mrdome_server::recording::Recording;
use mrdome_server::replay::{FrameMatch, ReplayOptions, ReplayReport, replay};

#[derive(Debug, clap::Args)]
pub struct ReplayArgs {
    /// The recording (`serve --record` wrote it).
    pub file: PathBuf,
    /// Where the recorded configuration's scene files are [default: the recorded working
    /// directory where it exists, else the current one].
    #[arg(long)]
    pub root: Option<PathBuf>,
    /// Print every frame's result, not only those that differ.
    #[arg(long)]
    pub frames: bool,
}

/// Replays the file and prints the comparison. On the adapter that recorded it, any frame
/// that is not identical fails the command; on another, the differences are the answer.
///
/// # Errors
/// The file cannot be read or replayed; frames differ on the recording's own adapter.
pub async fn run(args: &ReplayArgs) -> anyhow::Result<()> {
    let recording = Recording::open(&args.file)?;
    let header = &recording.header;
    eprintln!(
        "replaying session {:?}: {} events over {:.1} s, recorded by {} on {:?}",
        header.session,
        recording.events.len(),
        recording
            .events
            .last()
            .map_or(0.0, |e| e.at_ns as f64 / 1e9),
        header.build,
        header.adapter
    );
    if let Some(reason) = &recording.truncated {
        eprintln!("the file ends early (the server did not finish it): {reason}");
    }
    if let Some(lost) = recording.lost.filter(|&n| n > 0) {
        eprintln!("the server lost {lost} entries while recording: the replay may diverge");
    }
    let options = ReplayOptions {
        root: args.root.clone(),
    };
    let mut shown = 0;
    let report = replay(&recording, &options, |done, total| {
        let tenth = done * 10 / total.max(1);
        if tenth > shown {
            shown = tenth;
            eprintln!("  {}%", tenth * 10);
        }
    })
    .await
    .with_context(|| format!("cannot replay {}", args.file.display()))?;
    print(&report, args.frames);
    let same_adapter = report.adapter == report.recorded_adapter;
    if same_adapter && !report.identical() {
        anyhow::bail!(
            "on the recording's own adapter, {} of {} frames are not identical",
            report.frames.len() - report.same(),
            report.frames.len()
        );
    }
    Ok(())
}

fn print(report: &ReplayReport, every: bool) {
    for warning in &report.warnings {
        println!("warning: {warning}");
    }
    println!(
        "adapter: recorded {:?}, replayed {:?}",
        report.recorded_adapter, report.adapter
    );
    for frame in &report.frames {
        let line = match &frame.outcome {
            FrameMatch::Same if !every => continue,
            FrameMatch::Same => "identical".to_owned(),
            FrameMatch::Differs { psnr_db: Some(db) } => format!("differs, PSNR {db:.2} dB"),
            FrameMatch::Differs { psnr_db: None } => "differs (no recorded image)".to_owned(),
            FrameMatch::Missing(why) => format!("missing: {why}"),
        };
        println!(
            "user {} frame {} at {:.3} s: {line}",
            frame.user, frame.sequence, frame.at_s
        );
    }
    let psnr: Vec<f64> = report
        .frames
        .iter()
        .filter_map(|f| match f.outcome {
            FrameMatch::Differs { psnr_db } => psnr_db,
            _ => None,
        })
        .collect();
    let worst = psnr.iter().copied().fold(f64::INFINITY, f64::min);
    println!(
        "{} frames: {} identical, {} differ{}, {} missing; dropped {} (recorded {})",
        report.frames.len(),
        report.same(),
        report.differing(),
        if psnr.is_empty() {
            String::new()
        } else {
            format!(
                " (worst PSNR {worst:.2} dB over {} with images)",
                psnr.len()
            )
        },
        report.missing(),
        report.replayed_drops,
        report.recorded_drops
    );
}
