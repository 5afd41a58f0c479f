//! Frames made before the run: each client gets a short cycle of JPEGs of its synthetic
//! camera ([`SyntheticCamera`]), drawn and encoded on every core before the first client joins,
//! so that during the run the generator only sends bytes and the server gets the machine.
//! Clients with the same camera (seed, size, key colour, quality) share one cycle.

use std::collections::HashMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};

use mrdome_model::codec::JpegCodec;
use mrdome_protocol::KeyColor;
use mrdome_protocol::synthetic::SyntheticCamera;

/// What a cycle's frames depend on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct CycleKey {
    pub seed: u64,
    pub size: (u32, u32),
    pub key_color: KeyColor,
    pub quality: u8,
}

/// One camera's frames, sent in turn: frame `i` shows the camera's picture at
/// `i / fps` seconds, so a cycle of `fps` frames is a second of motion.
#[derive(Debug)]
pub struct Cycle {
    pub jpegs: Vec<Vec<u8>>,
}

impl Cycle {
    /// The JPEG to send as the client's `n`-th frame (counting from 0).
    pub fn frame(&self, n: u64) -> &[u8] {
        let i = usize::try_from(n % self.jpegs.len() as u64).unwrap_or(0);
        &self.jpegs[i]
    }
}

/// One frame drawn by a worker: its camera, its place in the cycle, and its JPEG.
type Drawn = (usize, usize, Vec<u8>);

/// Draws and encodes `frames` frames for each distinct key, spread over `threads` threads;
/// `progress` is told the frames done so far.
pub fn prepare(
    keys: &[CycleKey],
    frames: usize,
    fps: f64,
    threads: usize,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> anyhow::Result<HashMap<CycleKey, Arc<Cycle>>> {
    anyhow::ensure!(frames >= 1, "a frame cycle needs at least one frame");
    let mut distinct: Vec<CycleKey> = keys.to_vec();
    distinct.sort_by_key(|k| (k.seed, k.size, k.key_color.0, k.quality));
    distinct.dedup();
    let jobs: Vec<(usize, usize)> = (0..distinct.len())
        .flat_map(|k| (0..frames).map(move |f| (k, f)))
        .collect();
    let total = jobs.len();
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let cameras: Vec<SyntheticCamera> = distinct
        .iter()
        .map(|k| SyntheticCamera::new(k.seed, k.size.0, k.size.1, k.key_color))
        .collect();
    let results: Vec<anyhow::Result<Vec<Drawn>>> = std::thread::scope(|s| {
        let workers: Vec<_> = (0..threads.max(1))
            .map(|_| {
                s.spawn(|| {
                    let mut codec = JpegCodec::new()?;
                    let mut rgba = Vec::new();
                    let mut out = Vec::new();
                    loop {
                        let j = next.fetch_add(1, Ordering::Relaxed);
                        let Some(&(k, f)) = jobs.get(j) else {
                            return Ok(out);
                        };
                        let (camera, key) = (&cameras[k], &distinct[k]);
                        camera.render_into(f as f64 / fps, &mut rgba);
                        let mut jpeg = Vec::new();
                        codec.encode_rgba(&rgba, key.size.0, key.size.1, key.quality, &mut jpeg)?;
                        out.push((k, f, jpeg));
                        progress(done.fetch_add(1, Ordering::Relaxed) + 1, total);
                    }
                })
            })
            .collect();
        workers
            .into_iter()
            .map(|w| {
                w.join()
                    .unwrap_or_else(|_| Err(anyhow::anyhow!("a frame-drawing thread panicked")))
            })
            .collect()
    });
    let mut cycles: Vec<Vec<Vec<u8>>> = vec![vec![Vec::new(); frames]; distinct.len()];
    for result in results {
        for (k, f, jpeg) in result? {
            cycles[k][f] = jpeg;
        }
    }
    Ok(distinct
        .into_iter()
        .zip(cycles)
        .map(|(key, jpegs)| (key, Arc::new(Cycle { jpegs })))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clients_with_one_camera_share_a_cycle_and_frames_turn_round() -> anyhow::Result<()> {
        let key = |seed| CycleKey {
            seed,
            size: (64, 48),
            key_color: KeyColor([0, 255, 0]),
            quality: 80,
        };
        let cycles = prepare(&[key(1), key(2), key(1)], 3, 10.0, 2, &|_, _| {})?;
        assert_eq!(cycles.len(), 2);
        let one = &cycles[&key(1)];
        assert_eq!(one.jpegs.len(), 3);
        assert!(one.jpegs.iter().all(|j| j.starts_with(&[0xFF, 0xD8])));
        assert_eq!(one.frame(4), one.frame(1));
        assert_ne!(one.frame(0), one.frame(1), "the picture moves");
        Ok(())
    }
}
