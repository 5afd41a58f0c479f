//! `mrdome capture-plane`: a real surface's polygon from an outline traced on one camera frame,
//! offline, as the server will capture it (`mrdome_model::outline::capture`): the outline's
//! screen points are lifted along the camera's rays to the surface's plane, cleaned and
//! triangulated, and the surface's record (id, kind, plane pose, polygon in plane coordinates,
//! triangles, area, error per pixel, revision) is printed as JSON.
//!
//! The plane is given explicitly (`--plane`, a point on it and its normal). `--frame` checks
//! that every point lies in the camera frame traced on.

use std::path::PathBuf;

use anyhow::Context;
use mrdome_model::chroma_key::data;
use mrdome_model::outline::{self, Naming, PhantomKind, PlaneFrame};
use mrdome_protocol::Pose;

#[derive(Debug, clap::Args)]
pub struct CapturePlaneArgs {
    /// The camera's pose when the frame was taken: a JSON file of the protocol's pose
    /// (`position`, `orientation`, `intrinsics`, and `lens` for a fisheye).
    #[arg(long, value_name = "POSE.json")]
    pub pose: PathBuf,
    /// The traced outline in the frame's pixels: "x,y;x,y;...", at least three points.
    #[arg(long, value_name = "x,y;x,y;...")]
    pub outline: String,
    /// The surface's plane: a point on it and its normal, "px,py,pz;nx,ny,nz" (metres, world).
    #[arg(long, value_name = "px,py,pz;nx,ny,nz")]
    pub plane: String,
    /// The camera frame the outline was traced on (PNG or JPEG): every point must lie in it.
    #[arg(long, value_name = "FRAME.png")]
    pub frame: Option<PathBuf>,
    /// The surface's id.
    #[arg(long, default_value = "surface")]
    pub id: String,
    /// What the surface is: floor, table, wall or prop.
    #[arg(long, default_value = "table", value_parser = parse_kind)]
    pub kind: PhantomKind,
    /// The record's revision.
    #[arg(long, default_value_t = 1)]
    pub revision: u64,
}

fn parse_kind(text: &str) -> Result<PhantomKind, String> {
    serde_json::from_value(serde_json::Value::String(text.to_owned()))
        .map_err(|_| format!("{text:?} is not floor, table, wall or prop"))
}

/// Numbers separated by commas, exactly `N` of them.
fn numbers<const N: usize>(text: &str, what: &str) -> anyhow::Result<[f64; N]> {
    let values: Vec<f64> = text
        .split(',')
        .map(|v| {
            v.trim()
                .parse::<f64>()
                .with_context(|| format!("{what}: {v:?} is not a number"))
        })
        .collect::<anyhow::Result<_>>()?;
    values
        .try_into()
        .map_err(|v: Vec<f64>| anyhow::anyhow!("{what}: {N} numbers, got {} in {text:?}", v.len()))
}

/// `"x,y;x,y;..."` as points.
pub fn parse_outline(text: &str) -> anyhow::Result<Vec<[f64; 2]>> {
    text.split(';')
        .filter(|p| !p.trim().is_empty())
        .enumerate()
        .map(|(i, p)| numbers::<2>(p, &format!("outline point {i}")))
        .collect()
}

/// `"px,py,pz;nx,ny,nz"` as a plane.
pub fn parse_plane(text: &str) -> anyhow::Result<PlaneFrame> {
    let Some((point, normal)) = text.split_once(';') else {
        anyhow::bail!("--plane: a point and a normal, \"px,py,pz;nx,ny,nz\", got {text:?}");
    };
    let point = numbers::<3>(point, "the plane's point")?;
    let normal = numbers::<3>(normal, "the plane's normal")?;
    Ok(PlaneFrame::new(point, normal)?)
}

/// The surface's record as JSON.
///
/// # Errors
/// An unreadable pose or frame, a malformed outline or plane, a point outside the frame, or the
/// outline's own refusal (grazing or behind-camera points, a self-intersection, ...).
pub fn record(args: &CapturePlaneArgs) -> anyhow::Result<outline::PlaneRecord> {
    let text = std::fs::read_to_string(&args.pose)
        .with_context(|| format!("reading {}", args.pose.display()))?;
    let pose: Pose = serde_json::from_str(&text)
        .with_context(|| format!("{}: not a pose", args.pose.display()))?;
    let pose = pose
        .validated()
        .with_context(|| format!("{}: not a valid pose", args.pose.display()))?;
    let points = parse_outline(&args.outline)?;
    let plane = parse_plane(&args.plane)?;
    if let Some(path) = &args.frame {
        let frame = data::load_frame(path)?;
        let (w, h) = (f64::from(frame.width), f64::from(frame.height));
        if let Some(i) = points
            .iter()
            .position(|&[x, y]| !(0.0..=w).contains(&x) || !(0.0..=h).contains(&y))
        {
            anyhow::bail!(
                "outline point {i} {:?} lies outside the {w}x{h} frame {}",
                points[i],
                path.display()
            );
        }
    }
    let naming = Naming {
        id: args.id.clone(),
        kind: args.kind,
        revision: args.revision,
    };
    Ok(outline::capture(naming, &pose, &points, &plane)?)
}

/// Prints the record.
///
/// # Errors
/// As [`record`].
pub fn run(args: &CapturePlaneArgs) -> anyhow::Result<()> {
    let record = record(args)?;
    println!("{}", serde_json::to_string_pretty(&record)?);
    Ok(())
}

#[cfg(test)]
mod tests;
