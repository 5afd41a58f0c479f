//! Parses and validates every shader with naga, as wgpu does when it builds a shader module,
//! so a broken shader fails `cargo test` instead of the server's first frame.

use std::collections::BTreeSet;
use std::path::Path;

use naga::valid::{Capabilities, ValidationFlags, Validator};

#[test]
fn every_shader_parses_and_validates() {
    for (name, source) in mrdome_shaders::ALL {
        let module = match naga::front::wgsl::parse_str(source) {
            Ok(module) => module,
            Err(err) => panic!("{name} does not parse:\n{}", err.emit_to_string(source)),
        };
        let mut validator = Validator::new(ValidationFlags::all(), Capabilities::default());
        if let Err(err) = validator.validate(&module) {
            panic!("{name} does not validate:\n{}", err.emit_to_string(source));
        }
        assert!(!module.entry_points.is_empty(), "{name} has no entry point");
    }
}

#[test]
fn every_wgsl_file_is_listed_in_all() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let on_disk: BTreeSet<String> = std::fs::read_dir(&dir)
        .unwrap_or_else(|err| panic!("reading {}: {err}", dir.display()))
        .filter_map(|entry| entry.ok())
        .map(|entry| entry.file_name().to_string_lossy().into_owned())
        .filter(|name| name.ends_with(".wgsl"))
        .collect();
    let listed: BTreeSet<String> = mrdome_shaders::ALL
        .iter()
        .chain(mrdome_shaders::PARTS)
        .map(|(name, _)| (*name).to_owned())
        .collect();
    assert_eq!(
        on_disk, listed,
        "shaders/src/*.wgsl and mrdome_shaders::ALL disagree"
    );
    // A file may make several pipelines (with different parts), each listed once; a part is
    // never a pipeline of its own.
    let pipelines: BTreeSet<(&str, &str)> = mrdome_shaders::ALL.iter().copied().collect();
    assert_eq!(
        pipelines.len(),
        mrdome_shaders::ALL.len(),
        "a shader appears twice in ALL"
    );
    let parts: BTreeSet<&str> = mrdome_shaders::PARTS.iter().map(|(n, _)| *n).collect();
    assert_eq!(
        parts.len(),
        mrdome_shaders::PARTS.len(),
        "a part is listed twice"
    );
    assert!(
        mrdome_shaders::ALL.iter().all(|(n, _)| !parts.contains(n)),
        "a part is also listed as a pipeline"
    );
}

#[test]
fn listed_sources_match_their_files() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    for (name, source) in mrdome_shaders::ALL {
        let on_disk = std::fs::read_to_string(dir.join(name))
            .unwrap_or_else(|err| panic!("reading {name}: {err}"));
        // The file itself, followed by the appended parts it uses.
        let mut rest = source.strip_prefix(on_disk.as_str());
        while let Some(tail) = rest.filter(|t| !t.is_empty()) {
            rest = mrdome_shaders::PARTS
                .iter()
                .find_map(|(_, part)| tail.strip_prefix(part));
        }
        assert!(
            rest.is_some(),
            "{name} in ALL is not the file of that name (plus some of PARTS)"
        );
    }
}

/// `while` loops that are allowed, with why each ends: (file, its condition).
const ENDING_WHILES: &[(&str, &str)] = &[
    // Each pass clears the lowest set bit of `flips` (`flips &= flips - 1u`): at most 32.
    ("key.wgsl", "flips != 0u"),
];

/// The renderer builds these shaders without wgpu's hidden loop counter (`mrdome_render`'s `wgpu_util::shader_module`),
/// which is sound only if no loop can run forever. So every loop is a `for` whose counter
/// moves one way (`++`, `--`, `+=`, `/= 2u`) towards a bound, with neither the counter nor
/// anything in the bound assigned (or passed by pointer) in the body, or one of
/// [`ENDING_WHILES`]; `loop` is refused.
#[test]
fn every_loop_is_counted() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap_or_else(|err| panic!("reading {}: {err}", dir.display()))
        .filter_map(|entry| entry.ok())
        .map(|entry| entry.path())
        .filter(|path| path.extension().is_some_and(|e| e == "wgsl"))
        .collect();
    files.sort();
    let mut fors = 0;
    for path in files {
        let name = path
            .file_name()
            .unwrap_or_default()
            .to_string_lossy()
            .into_owned();
        let source = std::fs::read_to_string(&path)
            .unwrap_or_else(|err| panic!("reading {}: {err}", path.display()));
        let code = without_comments(&source);
        for (at, _) in code.match_indices("loop") {
            assert!(
                !is_word_at(&code, at, "loop"),
                "{name}: a `loop` statement; write a counted `for` (see every_loop_is_counted)"
            );
        }
        for (at, _) in code.match_indices("while") {
            if !is_word_at(&code, at, "while") {
                continue;
            }
            let (condition, _) = parenthesised(&code, at + "while".len())
                .unwrap_or_else(|| panic!("{name}: `while` without a condition"));
            assert!(
                ENDING_WHILES.contains(&(name.as_str(), condition.trim())),
                "{name}: `while ({condition})` is not known to end; add it to ENDING_WHILES \
                 with the reason, or write a counted `for`"
            );
        }
        for (at, _) in code.match_indices("for") {
            if !is_word_at(&code, at, "for") {
                continue;
            }
            let (header, end) = parenthesised(&code, at + "for".len())
                .unwrap_or_else(|| panic!("{name}: `for` without a header"));
            let body = braced(&code, end).unwrap_or_else(|| panic!("{name}: `for` without a body"));
            check_counted_for(&name, header, body);
            fors += 1;
        }
    }
    assert!(
        fors > 20,
        "found only {fors} for loops: is the scan broken?"
    );
}

/// Panics unless `for (header) { body }` is a counted loop (see [`every_loop_is_counted`]).
fn check_counted_for(name: &str, header: &str, body: &str) {
    let parts: Vec<&str> = header.split(';').map(str::trim).collect();
    let [init, condition, step] = parts[..] else {
        panic!("{name}: `for ({header})` is not `init; condition; step`");
    };
    let counter = init
        .strip_prefix("var ")
        .and_then(|rest| rest.split(['=', ':']).next())
        .map(str::trim)
        .filter(|c| !c.is_empty())
        .unwrap_or_else(|| panic!("{name}: `for ({header})` does not declare its counter"));
    let bound = [" < ", " > ", " <= ", " >= "]
        .iter()
        .find_map(|op| condition.strip_prefix(counter)?.strip_prefix(op))
        .unwrap_or_else(|| {
            panic!("{name}: `for ({header})`: the condition does not compare `{counter}`")
        });
    let steps = [
        format!("{counter}++"),
        format!("{counter}--"),
        format!("{counter} /= 2u"),
    ];
    let adds = step
        .strip_prefix(&format!("{counter} += "))
        .is_some_and(|by| !by.contains('-') && !by.trim().is_empty());
    assert!(
        steps.iter().any(|s| s == step) || adds,
        "{name}: `for ({header})`: `{step}` is not a one-way step of `{counter}`"
    );
    let bound_names = words(bound).filter(|w| !bound.contains(&format!("{w}(")));
    for variable in std::iter::once(counter).chain(bound_names) {
        assert!(
            !assigns(body, variable),
            "{name}: `for ({header})` assigns `{variable}` in its body"
        );
    }
}

#[test]
fn the_loop_check_refuses_loops_that_may_not_end() {
    let refused = |header: &str, body: &str| {
        std::panic::catch_unwind(|| check_counted_for("test.wgsl", header, body)).is_err()
    };
    assert!(!refused("var i = 0u; i < n; i++", "x += f(i);"));
    assert!(!refused("var h = 32u; h > 0u; h /= 2u", "x += h;"));
    assert!(!refused(
        "var i = lane; i < params.count; i += LANES",
        "x += i;"
    ));
    // No counter, no comparison of it, a step that may not move it one way.
    assert!(refused("; i < n; i++", ""));
    assert!(refused("var i = 0u; n > i; i++", ""));
    assert!(refused("var i = 0u; i < n; i = i * 2u", ""));
    assert!(refused("var i = 0u; i < n; i += 0u - 1u", ""));
    // The body moves the counter or the bound.
    assert!(refused("var i = 0u; i < n; i++", "i = 0u;"));
    assert!(refused("var i = 0u; i < n; i++", "if (c) { i--; }"));
    assert!(refused("var i = 0u; i < select(0u, n, c); i++", "n += 1u;"));
    assert!(refused("var i = 0u; i < n; i++", "step(&i);"));
    // Comparisons and other names are not assignments.
    assert!(!refused(
        "var i = 0u; i < n; i++",
        "let ok = i == n; let nn = 1u; var m = n;"
    ));
}

/// `code` with `//` comments blanked out (same length, so offsets still match).
fn without_comments(code: &str) -> String {
    code.lines()
        .map(|line| match line.find("//") {
            Some(at) => format!("{}{}", &line[..at], " ".repeat(line.len() - at)),
            None => line.to_owned(),
        })
        .collect::<Vec<_>>()
        .join("\n")
}

fn is_ident_char(c: char) -> bool {
    c.is_ascii_alphanumeric() || c == '_'
}

/// Whether `word` at byte `at` of `code` stands alone (not part of a longer identifier).
fn is_word_at(code: &str, at: usize, word: &str) -> bool {
    let before = code[..at]
        .chars()
        .next_back()
        .is_none_or(|c| !is_ident_char(c));
    let after = code[at + word.len()..]
        .chars()
        .next()
        .is_none_or(|c| !is_ident_char(c));
    before && after
}

/// The text inside the parentheses that open after `from` (skipping blanks), and the offset
/// just past the closing one.
fn parenthesised(code: &str, from: usize) -> Option<(&str, usize)> {
    let open = from + code[from..].find(|c: char| !c.is_whitespace())?;
    (code[open..].starts_with('(')).then_some(())?;
    let close = matching(code, open, '(', ')')?;
    Some((&code[open + 1..close], close + 1))
}

/// The text inside the braces that open after `from`.
fn braced(code: &str, from: usize) -> Option<&str> {
    let open = from + code[from..].find(|c: char| !c.is_whitespace())?;
    (code[open..].starts_with('{')).then_some(())?;
    let close = matching(code, open, '{', '}')?;
    Some(&code[open + 1..close])
}

/// Offset of the bracket that closes the one at `open`.
fn matching(code: &str, open: usize, opening: char, closing: char) -> Option<usize> {
    let mut depth = 0usize;
    for (i, c) in code[open..].char_indices() {
        if c == opening {
            depth += 1;
        } else if c == closing {
            depth -= 1;
            if depth == 0 {
                return Some(open + i);
            }
        }
    }
    None
}

/// The identifiers in `expression`.
fn words(expression: &str) -> impl Iterator<Item = &str> {
    expression
        .split(|c: char| !is_ident_char(c))
        .filter(|w| w.starts_with(|c: char| c.is_ascii_alphabetic() || c == '_'))
}

/// Whether `body` assigns `variable` (`=`, a compound assignment, `++` or `--`) or takes a
/// pointer to it (`&variable`, which a function could write through).
fn assigns(body: &str, variable: &str) -> bool {
    body.match_indices(variable).any(|(at, _)| {
        if !is_word_at(body, at, variable) {
            return false;
        }
        let before = body[..at].trim_end();
        if before.ends_with('&') && !before.ends_with("&&") {
            return true;
        }
        let rest = body[at + variable.len()..].trim_start();
        let compound = [
            "+=", "-=", "*=", "/=", "%=", "&=", "|=", "^=", "<<=", ">>=", "++", "--",
        ];
        compound.iter().any(|op| rest.starts_with(op))
            || (rest.starts_with('=') && !rest.starts_with("=="))
    })
}
