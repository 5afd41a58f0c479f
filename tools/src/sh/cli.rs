//! `mrdome sh`: project a probe (or read coefficients), window them, and print the
//! coefficients, the irradiance at a normal, or the irradiance error against the probe.
//!
//! Without `--irradiance` or `--error` it prints the coefficients: with `--json` exactly
//! `{"order": N, "coefficients": [[r, g, b], ...]}` in DESIGN's order (the format `--coeffs`
//! reads back), else a table. With either flag it prints those results instead: with `--json`
//! one object with `order`, `window` and the `irradiance` and/or `error` asked for.

use std::io::Write;
use std::path::PathBuf;

use anyhow::{Context, bail};

use mrdome_model::sh::basis::{ShCoefficients, index};
use mrdome_model::sh::envmap::EnvironmentMap;
use mrdome_model::sh::irradiance::{irradiance, irradiance_error, luminance};
use mrdome_model::sh::project::project;
use mrdome_model::sh::window::{self, ResolvedWindow, Window, WindowParseError};

/// Normals the error is measured at unless `--normals` says otherwise.
pub const DEFAULT_ERROR_NORMALS: usize = 400;

#[derive(Debug, clap::Args)]
pub struct ShArgs {
    /// Radiance .hdr equirectangular probe to project.
    #[arg(long, value_name = "P.hdr", required_unless_present = "coeffs")]
    pub probe: Option<PathBuf>,
    /// Read coefficients (JSON as `--json` prints them) instead of projecting a probe.
    #[arg(long, value_name = "C.json", conflicts_with = "probe")]
    pub coeffs: Option<PathBuf>,
    /// SH order, 0 to 4 [default: 2 for a probe, the file's for --coeffs; a lower order
    /// truncates the file's].
    #[arg(long)]
    pub order: Option<usize>,
    /// Window against ringing: none, auto (the least Hanning window that keeps irradiance
    /// non-negative) or a Hanning width W.
    #[arg(long, default_value = "none", value_parser = parse_window)]
    pub window: Window,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Print the irradiance E at this normal (normalised), X,Y,Z.
    #[arg(long, value_name = "X,Y,Z", value_parser = parse_normal, allow_hyphen_values = true)]
    pub irradiance: Option<[f64; 3]>,
    /// Print the irradiance error against the probe's exact cosine integral (needs --probe).
    #[arg(long)]
    pub error: bool,
    /// Normals (a Fibonacci sphere) the error is measured at.
    #[arg(long, default_value_t = DEFAULT_ERROR_NORMALS)]
    pub normals: usize,
}

fn parse_window(text: &str) -> Result<Window, WindowParseError> {
    text.parse()
}

/// A normal that is not three finite numbers X,Y,Z, not all zero.
#[derive(Debug, thiserror::Error)]
enum NormalError {
    #[error("expected X,Y,Z: {0}")]
    Number(#[from] std::num::ParseFloatError),
    #[error("expected three numbers X,Y,Z")]
    Count,
    #[error("the normal must be finite and not zero")]
    Degenerate,
}

fn parse_normal(text: &str) -> Result<[f64; 3], NormalError> {
    let parts: Vec<f64> = text
        .split(',')
        .map(|p| p.trim().parse::<f64>())
        .collect::<Result<_, _>>()?;
    let n: [f64; 3] = parts.try_into().map_err(|_| NormalError::Count)?;
    if !n.iter().all(|v| v.is_finite()) || n.iter().all(|v| *v == 0.0) {
        return Err(NormalError::Degenerate);
    }
    Ok(n)
}

/// `mrdome sh`: prints [`report`].
///
/// # Errors
/// As [`report`], or when stdout cannot be written.
pub fn run(args: &ShArgs) -> anyhow::Result<()> {
    let text = report(args)?;
    std::io::stdout()
        .write_all(text.as_bytes())
        .context("writing the report")
}

/// The text `mrdome sh` prints for `args`.
///
/// # Errors
/// An unreadable or invalid probe or coefficient file, an unsupported order, `--error` without
/// a probe, or an automatic window that cannot be found.
pub fn report(args: &ShArgs) -> anyhow::Result<String> {
    let (map, radiance, source) = match (&args.probe, &args.coeffs) {
        (Some(path), _) => {
            let map = EnvironmentMap::load_hdr(path)?;
            let order = args.order.unwrap_or(2);
            let coeffs = project(&map, order)?;
            let source = format!("{} ({}x{})", path.display(), map.width(), map.height());
            (Some(map), coeffs, source)
        }
        (None, Some(path)) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("cannot read {}", path.display()))?;
            let coeffs =
                ShCoefficients::from_json(&text).with_context(|| format!("{}", path.display()))?;
            let coeffs = match args.order {
                Some(order) => coeffs.truncated(order).with_context(|| {
                    format!("{} holds order {}", path.display(), coeffs.order())
                })?,
                None => coeffs,
            };
            (None, coeffs, path.display().to_string())
        }
        (None, None) => bail!("give --probe P.hdr or --coeffs C.json"),
    };
    let (coeffs, applied) = window::apply(args.window, &radiance)?;
    if args.irradiance.is_none() && !args.error {
        return Ok(if args.json {
            coeffs.to_json() + "\n"
        } else {
            coefficient_table(&coeffs, &source, applied)
        });
    }
    let mut json = serde_json::json!({ "order": coeffs.order(), "window": applied.to_string() });
    let mut text = format!(
        "SH order {} of {source}, window {applied}\n",
        coeffs.order()
    );
    if let Some(normal) = args.irradiance {
        let len = normal.iter().map(|v| v * v).sum::<f64>().sqrt();
        let n = normal.map(|v| v / len);
        let e = irradiance(&coeffs, n);
        json["irradiance"] = serde_json::json!({ "normal": n, "rgb": e });
        text += &format!(
            "E({:.4}, {:.4}, {:.4}) = ({:.6}, {:.6}, {:.6}), luminance {:.6}\n",
            n[0],
            n[1],
            n[2],
            e[0],
            e[1],
            e[2],
            luminance(e)
        );
    }
    if args.error {
        let Some(map) = &map else {
            bail!("--error compares against a probe: give --probe P.hdr");
        };
        if args.normals == 0 {
            bail!("--normals must be at least 1");
        }
        let err = irradiance_error(map, &coeffs, args.normals);
        json["error"] = serde_json::to_value(err)?;
        text += &format!(
            "irradiance error at {} normals (luminance): mean {:.3} %, max {:.3} %, lowest SH irradiance {:.6}\n",
            err.normals,
            100.0 * err.mean,
            100.0 * err.max,
            err.min_sh
        );
    }
    Ok(if args.json {
        serde_json::to_string_pretty(&json)? + "\n"
    } else {
        text
    })
}

fn coefficient_table(c: &ShCoefficients, source: &str, window: ResolvedWindow) -> String {
    let mut text = format!(
        "SH order {} of {source}, window {window}\n{:>3} {:>2} {:>3} {:>14} {:>14} {:>14}\n",
        c.order(),
        "i",
        "l",
        "m",
        "R",
        "G",
        "B"
    );
    for l in 0..=c.order() {
        for m in -(l as i64)..=l as i64 {
            let v = c.get(l, m);
            text += &format!(
                "{:>3} {:>2} {:>3} {:>14.6e} {:>14.6e} {:>14.6e}\n",
                index(l, m),
                l,
                m,
                v[0],
                v[1],
                v[2]
            );
        }
    }
    text
}
