//! `mrdome capture`: a capture client that streams an HDR probe to a server as live
//! environment captures, turning it about the vertical axis as it goes, so that the light on
//! the virtual objects (and their shadows on the phantoms) can be watched following the room.
//! It stands in for a spherical camera and shows what one has to send: `MREN` messages, a few
//! per second, each answered by the coefficients the server now lights with.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use mrdome_protocol::client::{Client, ServerEvent};
use mrdome_protocol::{EnvironmentFrameHeader, Hello, KeyColor, ServerMessage};

use mrdome_model::sh::EnvironmentMap;

#[derive(Debug, clap::Args)]
pub struct CaptureArgs {
    /// WebSocket URL of the server.
    #[arg(long, default_value = "ws://127.0.0.1:8080/ws")]
    pub url: String,
    /// Session to join.
    #[arg(long, default_value = "demo")]
    pub session: String,
    /// Join token, when the session needs one.
    #[arg(long)]
    pub token: Option<String>,
    /// Radiance `.hdr` equirectangular probe to stream.
    #[arg(long, value_name = "P.hdr")]
    pub probe: PathBuf,
    /// Captures per second (the server takes at most 10).
    #[arg(long, default_value_t = 4.0)]
    pub rate: f64,
    /// How long to stream, in seconds.
    #[arg(long, default_value_t = 10.0)]
    pub seconds: f64,
    /// Degrees per second the probe turns about +y (0: the same capture every time).
    #[arg(long, default_value_t = 36.0)]
    pub turn: f64,
    /// Multiplies every texel, as a room whose lights are dimmed or brightened.
    #[arg(long, default_value_t = 1.0)]
    pub gain: f32,
}

/// Streams the probe until `--seconds` have passed; fails on a refused capture.
///
/// # Errors
/// Bad arguments, an unreadable probe, no connection, or a capture the server refused.
pub async fn run(args: &CaptureArgs) -> anyhow::Result<()> {
    if !(args.rate.is_finite() && args.rate > 0.0 && args.rate <= 10.0) {
        bail!(
            "--rate must be above 0 and at most 10 per second, got {}",
            args.rate
        );
    }
    if !(args.seconds.is_finite() && args.seconds >= 0.0 && args.turn.is_finite()) {
        bail!("--seconds must be >= 0 and --turn finite");
    }
    if !(args.gain.is_finite() && args.gain >= 0.0) {
        bail!("--gain must be finite and >= 0, got {}", args.gain);
    }
    let probe = EnvironmentMap::load_hdr(&args.probe)
        .with_context(|| format!("reading {}", args.probe.display()))?;
    let mut hello = Hello::new(&args.session, "capture", KeyColor::new(0x00, 0xff, 0x40));
    if let Some(token) = &args.token {
        hello = hello.with_token(token);
    }
    let (mut client, welcome) = Client::connect(&args.url, hello)
        .await
        .with_context(|| format!("joining {}", args.url))?;
    eprintln!(
        "capture: joined {} as user {}; {}x{} probe, {} per second for {} s, turning {} deg/s",
        welcome.session,
        welcome.user_id,
        probe.width(),
        probe.height(),
        args.rate,
        args.seconds,
        args.turn
    );
    let started = Instant::now();
    let period = Duration::from_secs_f64(1.0 / args.rate);
    let mut sent = 0u32;
    loop {
        let t = started.elapsed().as_secs_f64();
        if t > args.seconds {
            break;
        }
        let columns = (args.turn * t / 360.0 * f64::from(probe.width())).round() as i64;
        let map = probe.rotated_columns(columns);
        let texels: Vec<[f32; 3]> = map
            .texels()
            .iter()
            .map(|c| c.map(|v| v * args.gain))
            .collect();
        let capture_time_us = (t * 1e6) as u64;
        let message = EnvironmentFrameHeader::rgb32f_message(
            capture_time_us,
            map.width(),
            map.height(),
            &texels,
        );
        let sent_at = Instant::now();
        client
            .send_raw_binary(message)
            .await
            .context("sending a capture")?;
        loop {
            let event = tokio::time::timeout(Duration::from_secs(10), client.next_event())
                .await
                .context("no answer to a capture within 10 s")?
                .context("reading the server's answer")?;
            match event {
                ServerEvent::Message(ServerMessage::Environment { coefficients, .. }) => {
                    let l00 = coefficients.first().copied().unwrap_or_default();
                    eprintln!(
                        "capture {sent}: t = {t:.2} s, turned {:.0} deg, L00 = ({:.3}, {:.3}, {:.3}), answered in {:.1} ms",
                        args.turn * t,
                        l00[0],
                        l00[1],
                        l00[2],
                        sent_at.elapsed().as_secs_f64() * 1e3
                    );
                    break;
                }
                ServerEvent::Message(ServerMessage::Error(e)) => {
                    bail!("the server refused a capture: {} ({})", e.message, e.code)
                }
                ServerEvent::Closed { code, reason } => {
                    bail!("the server closed the connection ({code:?}): {reason}")
                }
                // Nothing else is addressed to a client that sends no camera frames.
                ServerEvent::Message(_) | ServerEvent::Frame(_) => {}
            }
        }
        sent += 1;
        let next = started + period * sent;
        tokio::time::sleep_until(next.into()).await;
    }
    client.close().await.context("leaving")?;
    eprintln!("capture: {sent} captures sent");
    Ok(())
}
