//! Every checked-in input replayed through its target, as CI runs it without the fuzzer: the
//! seed corpora and the regression inputs, each of which once made its target fail; and the
//! seeds as `seeds::all` makes them now, each accepted by its decoder.

use std::collections::BTreeMap;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::Path;

use mrdome_fuzz::{TARGETS, seeds};

/// The files of `dir` by name, none when it does not exist.
fn files(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return BTreeMap::new();
    };
    entries
        .filter_map(Result::ok)
        .filter(|e| e.path().is_file())
        .map(|e| {
            let bytes = std::fs::read(e.path())
                .unwrap_or_else(|err| panic!("reading {}: {err}", e.path().display()));
            (e.file_name().to_string_lossy().into_owned(), bytes)
        })
        .collect()
}

#[test]
fn every_seed_is_accepted_and_every_target_has_a_corpus() {
    let seeds = seeds::all();
    let mut refused = Vec::new();
    for t in TARGETS {
        let own: Vec<_> = seeds.iter().filter(|s| s.target == t.name).collect();
        assert!(!own.is_empty(), "{} has no seed", t.name);
        refused.extend(
            own.iter()
                .filter(|s| !(t.run)(&s.bytes))
                .map(|s| format!("{}/{}", t.name, s.name)),
        );
        assert!(
            !files(&t.corpus_dir()).is_empty(),
            "fuzz/corpus/{} is empty (`cargo run -p mrdome-fuzz` writes the seeds)",
            t.name
        );
    }
    assert!(refused.is_empty(), "seeds refused: {refused:?}");
    let total: usize = seeds.iter().map(|s| s.bytes.len()).sum();
    assert!(total < 64 << 10, "the seeds are {total} bytes");
}

#[test]
fn every_seed_and_regression_input_replays_without_a_failure() {
    let mut failures = Vec::new();
    let mut replayed = 0;
    for t in TARGETS {
        for (folder, seeds) in [(t.corpus_dir(), true), (t.regressions_dir(), false)] {
            for (name, bytes) in files(&folder) {
                replayed += 1;
                match catch_unwind(AssertUnwindSafe(|| (t.run)(&bytes))) {
                    Ok(accepted) if accepted || !seeds => {}
                    Ok(_) => {
                        failures.push(format!("{}/{name}: a seed is refused", folder.display()))
                    }
                    Err(panic) => {
                        let why = panic
                            .downcast_ref::<String>()
                            .cloned()
                            .or_else(|| panic.downcast_ref::<&str>().map(|s| (*s).to_owned()))
                            .unwrap_or_default();
                        failures.push(format!("{}/{name}: {why}", folder.display()));
                    }
                }
            }
        }
    }
    assert!(replayed >= TARGETS.len(), "replayed only {replayed} inputs");
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn every_target_has_a_libfuzzer_binary() {
    let harness = mrdome_fuzz::targets::fuzz_dir().join("libfuzzer");
    let manifest = std::fs::read_to_string(harness.join("Cargo.toml")).expect("its manifest");
    let mut declared: Vec<&str> = manifest
        .lines()
        .filter_map(|l| l.strip_prefix("name = \""))
        .filter_map(|l| l.strip_suffix('"'))
        .filter(|name| *name != "mrdome-fuzz-libfuzzer")
        .collect();
    declared.sort_unstable();
    let mut names: Vec<&str> = TARGETS.iter().map(|t| t.name).collect();
    names.sort_unstable();
    assert_eq!(declared, names, "fuzz/libfuzzer/Cargo.toml's binaries");
    for name in names {
        let source = harness.join("fuzz_targets").join(format!("{name}.rs"));
        let text = std::fs::read_to_string(&source)
            .unwrap_or_else(|err| panic!("reading {}: {err}", source.display()));
        assert!(
            text.contains(&format!("mrdome_fuzz::target(\"{name}\")")),
            "{} runs another target",
            source.display()
        );
    }
}
