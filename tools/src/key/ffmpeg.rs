//! FFmpeg's `chromakey` filter as a subprocess, for the benchmark's comparison only (no test
//! depends on FFmpeg).
//!
//! Frames go in as raw RGBA on stdin, from one process per batch, so start-up is paid once
//! per batch. `chromakey` works on YUV: each frame is converted to YUVA 4:4:4 (no chroma
//! subsampling, the most favourable layout for the filter) in limited ("tv", FFmpeg's default)
//! or full ("pc") range; the filter converts the key colour with full-range coefficients, so
//! the two ranges score differently and the benchmark tries both. The filter's alpha (255 =
//! kept = real) is the matte.
//!
//! [`sweep`] keys a batch with several blends at once (`split`, one `chromakey` per blend,
//! `alphaextract`, `hstack`) and returns the alpha planes as they are. [`time`] runs what a
//! keying stage would: RGBA in, one setting, RGBA with the matte in alpha out.

use std::io::{Read, Write};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use mrdome_protocol::KeyColor;
use serde::Serialize;

/// The program run; found on `PATH`.
pub const PROGRAM: &str = "ffmpeg";

/// How the RGBA frame is converted to the YUVA the filter needs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Range {
    /// Limited range, FFmpeg's default for RGB to YUV.
    Tv,
    /// Full range.
    Pc,
}

impl Range {
    fn name(self) -> &'static str {
        match self {
            Range::Tv => "tv",
            Range::Pc => "pc",
        }
    }
}

/// One setting of the filter.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Setting {
    pub similarity: f64,
    pub blend: f64,
    pub range: Range,
}

fn chromakey(key: KeyColor, similarity: f64, blend: f64) -> String {
    let [r, g, b] = key.0;
    format!("chromakey=color=0x{r:02x}{g:02x}{b:02x}:similarity={similarity}:blend={blend}")
}

/// Why FFmpeg could not be used.
#[derive(Debug, thiserror::Error)]
pub enum FfmpegError {
    #[error(
        "cannot run `{PROGRAM}` ({0}): `mrdome bench key` compares against FFmpeg's chromakey filter; install it (Debian: apt-get install ffmpeg, as deploy/install-deps.sh does) or put it on PATH"
    )]
    Missing(#[source] std::io::Error),
    #[error("`{PROGRAM}` failed ({status}): {stderr}")]
    Failed { status: String, stderr: String },
    #[error("`{PROGRAM}` returned {actual} bytes where {expected} were expected")]
    ShortOutput { expected: usize, actual: usize },
    #[error("talking to `{PROGRAM}`: {0}")]
    Io(#[from] std::io::Error),
}

/// FFmpeg's version line, or why it cannot be run.
///
/// # Errors
/// [`FfmpegError::Missing`] when the program cannot be started, [`FfmpegError::Failed`] when
/// it does not answer `-version`.
pub fn version() -> Result<String, FfmpegError> {
    let output = Command::new(PROGRAM)
        .arg("-version")
        .stdin(Stdio::null())
        .output()
        .map_err(FfmpegError::Missing)?;
    if !output.status.success() {
        return Err(FfmpegError::Failed {
            status: output.status.to_string(),
            stderr: String::from_utf8_lossy(&output.stderr).into_owned(),
        });
    }
    Ok(String::from_utf8_lossy(&output.stdout)
        .lines()
        .next()
        .unwrap_or_default()
        .to_owned())
}

/// One FFmpeg process: `filter` is a `-filter_complex` graph from `[0:v]` to `[out]`, the
/// frames are sent `repeat` times, output is raw `out_format` of `total_bytes`, of which the
/// first `keep_bytes` are kept (the rest is counted, not kept).
struct Job<'a> {
    filter: &'a str,
    out_format: &'a str,
    repeat: usize,
    keep_bytes: usize,
    total_bytes: usize,
}

/// Runs `job` over `frames`; returns the kept output and the process's wall time.
fn pipe(
    frames: &[&[u8]],
    width: u32,
    height: u32,
    job: &Job<'_>,
) -> Result<(Vec<u8>, Duration), FfmpegError> {
    let Job {
        filter,
        out_format,
        repeat,
        keep_bytes,
        total_bytes,
    } = *job;
    let started = Instant::now();
    let mut child = Command::new(PROGRAM)
        .args(["-hide_banner", "-loglevel", "error", "-nostdin"])
        .args(["-f", "rawvideo", "-pix_fmt", "rgba", "-s"])
        .arg(format!("{width}x{height}"))
        .args(["-i", "pipe:0", "-filter_complex"])
        .arg(filter)
        .args([
            "-map", "[out]", "-f", "rawvideo", "-pix_fmt", out_format, "pipe:1",
        ])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(FfmpegError::Missing)?;
    let (Some(mut stdin), Some(mut stdout), Some(mut stderr)) =
        (child.stdin.take(), child.stdout.take(), child.stderr.take())
    else {
        return Err(FfmpegError::Io(std::io::Error::other(
            "the child's pipes were not opened",
        )));
    };
    let (written, errors, read) = std::thread::scope(|scope| {
        let writer = scope.spawn(move || -> std::io::Result<()> {
            for _ in 0..repeat {
                for frame in frames {
                    stdin.write_all(frame)?;
                }
            }
            Ok(())
        });
        let errors = scope.spawn(move || {
            let mut text = String::new();
            stderr.read_to_string(&mut text).map(|_| text)
        });
        let mut kept = Vec::with_capacity(keep_bytes);
        let mut buf = vec![0u8; 1 << 16];
        let mut total = 0usize;
        let read = loop {
            match stdout.read(&mut buf) {
                Ok(0) => break Ok(total),
                Ok(n) => {
                    let room = keep_bytes.saturating_sub(kept.len()).min(n);
                    kept.extend_from_slice(&buf[..room]);
                    total += n;
                }
                Err(err) => break Err(err),
            }
        };
        (
            writer.join(),
            errors.join(),
            read.map(|total| (kept, total)),
        )
    });
    let status = child.wait()?;
    let elapsed = started.elapsed();
    if !status.success() {
        let stderr = match errors {
            Ok(Ok(text)) => text,
            _ => String::new(),
        };
        return Err(FfmpegError::Failed {
            status: status.to_string(),
            stderr,
        });
    }
    match written {
        Ok(result) => result?,
        Err(_) => {
            return Err(FfmpegError::Io(std::io::Error::other(
                "the writer panicked",
            )));
        }
    }
    let (kept, total) = read?;
    if total != total_bytes {
        return Err(FfmpegError::ShortOutput {
            expected: total_bytes,
            actual: total,
        });
    }
    Ok((kept, elapsed))
}

/// Keys each frame (tightly packed RGBA8) once per blend in `blends`, with one similarity and
/// range, in one process. Returns `[blend][frame]` alpha planes (255 = real).
///
/// # Errors
/// An [`FfmpegError`] when the process cannot run, fails, or returns too little.
pub fn sweep(
    frames: &[&[u8]],
    width: u32,
    height: u32,
    key: KeyColor,
    range: Range,
    similarity: f64,
    blends: &[f64],
) -> Result<Vec<Vec<Vec<u8>>>, FfmpegError> {
    let n = blends.len();
    let labels: String = (0..n).map(|i| format!("[s{i}]")).collect();
    let mut filter = format!(
        "[0:v]scale=out_range={},format=yuva444p,split={n}{labels}",
        range.name()
    );
    for (i, &blend) in blends.iter().enumerate() {
        filter.push_str(&format!(
            ";[s{i}]{},alphaextract[a{i}]",
            chromakey(key, similarity, blend)
        ));
    }
    let stacked: String = (0..n).map(|i| format!("[a{i}]")).collect();
    if n == 1 {
        filter.push_str(&format!(";{stacked}null[out]"));
    } else {
        filter.push_str(&format!(";{stacked}hstack=inputs={n}[out]"));
    }
    let (w, h) = (width as usize, height as usize);
    let bytes = w * h * n * frames.len();
    let job = Job {
        filter: &filter,
        out_format: "gray",
        repeat: 1,
        keep_bytes: bytes,
        total_bytes: bytes,
    };
    let (out, _) = pipe(frames, width, height, &job)?;
    // Each output frame is the n alpha planes side by side, row by row.
    let mut planes = vec![vec![Vec::with_capacity(w * h); frames.len()]; n];
    for (f, frame) in out.chunks_exact(w * h * n).enumerate() {
        for row in frame.chunks_exact(w * n) {
            for (b, plane) in row.chunks_exact(w).enumerate() {
                planes[b][f].extend_from_slice(plane);
            }
        }
    }
    Ok(planes)
}

/// Wall time of one process keying `frames` `repeat` times with `setting`, RGBA in and RGBA
/// out: converting to YUVA, the filter, converting back and both pipes, start-up included.
///
/// # Errors
/// An [`FfmpegError`] when the process cannot run, fails, or returns too little.
pub fn time(
    frames: &[&[u8]],
    width: u32,
    height: u32,
    key: KeyColor,
    setting: &Setting,
    repeat: usize,
) -> Result<Duration, FfmpegError> {
    let range = setting.range.name();
    let filter = format!(
        "[0:v]scale=out_range={range},format=yuva444p,{},scale=in_range={range},format=rgba[out]",
        chromakey(key, setting.similarity, setting.blend)
    );
    let total = width as usize * height as usize * 4 * frames.len() * repeat;
    let job = Job {
        filter: &filter,
        out_format: "rgba",
        repeat,
        keep_bytes: 0,
        total_bytes: total,
    };
    let (_, elapsed) = pipe(frames, width, height, &job)?;
    Ok(elapsed)
}
