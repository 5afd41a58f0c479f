//! `mrdome sh` as a user runs it.

use std::path::PathBuf;

use crate::sh::cli::{ShArgs, report};
use mrdome_model::sh::{ShCoefficients, Window};

fn args(probe: Option<std::path::PathBuf>) -> ShArgs {
    ShArgs {
        probe,
        coeffs: None,
        order: None,
        window: Window::None,
        json: true,
        irradiance: None,
        error: false,
        normals: 400,
    }
}

#[test]
fn the_tool_prints_coefficients_irradiance_and_error() {
    let grace = probes_dir().join("grace.hdr");
    let json = report(&args(Some(grace.clone()))).expect("coefficients");
    let value: serde_json::Value = serde_json::from_str(&json).expect("JSON");
    let keys: Vec<&String> = value.as_object().expect("object").keys().collect();
    assert_eq!(keys, ["coefficients", "order"]);
    assert_eq!(value["order"], 2);
    assert_eq!(value["coefficients"].as_array().expect("array").len(), 9);
    let coeffs = ShCoefficients::from_json(&json).expect("reads back");

    // --coeffs reads it back and gives the same irradiance.
    let file = std::env::temp_dir().join(format!("mrdome-sh-cli-{}.json", std::process::id()));
    std::fs::write(&file, &json).expect("write");
    let mut from_file = args(None);
    from_file.coeffs = Some(file.clone());
    from_file.irradiance = Some([0.0, 2.0, 0.0]);
    let mut from_probe = args(Some(grace.clone()));
    from_probe.irradiance = Some([0.0, 2.0, 0.0]);
    let a: serde_json::Value =
        serde_json::from_str(&report(&from_file).expect("file")).expect("JSON");
    let b: serde_json::Value =
        serde_json::from_str(&report(&from_probe).expect("probe")).expect("JSON");
    assert_eq!(a["irradiance"], b["irradiance"]);
    let e = mrdome_model::sh::irradiance(&coeffs, [0.0, 1.0, 0.0]);
    let printed = a["irradiance"]["rgb"][0].as_f64().expect("a number");
    assert!(
        (printed - e[0]).abs() < 1e-12 * e[0],
        "{printed} vs {}",
        e[0]
    );
    // --error needs the probe; truncation to a lower order works, a higher one is refused.
    from_file.error = true;
    assert!(report(&from_file).is_err());
    from_file.error = false;
    from_file.order = Some(1);
    assert!(
        report(&from_file)
            .expect("order 1")
            .contains("\"order\": 1")
    );
    from_file.order = Some(3);
    assert!(report(&from_file).is_err());
    std::fs::remove_file(&file).ok();

    let mut error = args(Some(grace));
    error.error = true;
    error.json = false;
    error.window = Window::Auto;
    let text = report(&error).expect("error");
    assert!(text.contains("irradiance error at 400 normals"), "{text}");
    error.irradiance = None;
    error.error = false;
    let table = report(&error).expect("table");
    assert_eq!(table.lines().count(), 2 + 9, "{table}");
}

#[test]
fn the_tool_reports_bad_input_clearly() {
    let missing = report(&args(Some("/nonexistent/p.hdr".into()))).expect_err("missing");
    assert!(format!("{missing:#}").contains("/nonexistent/p.hdr"));
    let mut high = args(Some(probes_dir().join("grace.hdr")));
    high.order = Some(5);
    assert!(format!("{:#}", report(&high).expect_err("order")).contains("order 5"));
    let none = report(&args(None)).expect_err("nothing to read");
    assert!(none.to_string().contains("--probe"));
}

/// `../shared/data/probes` relative to the repository root.
fn probes_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/probes")
}
