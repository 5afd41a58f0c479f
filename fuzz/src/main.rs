//! Writes every target's seeds (`mrdome_fuzz::seeds::all`) into a folder per target:
//! `cargo run --release -p mrdome-fuzz [DIR]`, by default into `fuzz/corpus/`, replacing
//! what each target's folder held.

use std::path::PathBuf;

fn main() -> std::io::Result<()> {
    let root = std::env::args_os().nth(1).map_or_else(
        || mrdome_fuzz::targets::fuzz_dir().join("corpus"),
        PathBuf::from,
    );
    let seeds = mrdome_fuzz::seeds::all();
    for target in mrdome_fuzz::TARGETS {
        let dir = root.join(target.name);
        if dir.exists() {
            std::fs::remove_dir_all(&dir)?;
        }
        std::fs::create_dir_all(&dir)?;
        let mut written = 0;
        for seed in seeds.iter().filter(|s| s.target == target.name) {
            std::fs::write(dir.join(&seed.name), &seed.bytes)?;
            written += seed.bytes.len();
        }
        println!("{}: {written} bytes of seeds", dir.display());
    }
    Ok(())
}
