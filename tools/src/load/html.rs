//! The run's report as one self-contained HTML page: the thresholds, the total and each
//! client, the server's stages, what the generator cost, and time series of the frame rate,
//! the latency percentiles and the loss, drawn with the project's plotting ([`crate::plot`])
//! and embedded as PNG. Nothing is fetched from elsewhere, so it opens offline.

use std::io::Cursor;
use std::path::Path;

use base64::Engine as _;

use super::report::{ClientReport, LoadReport};
use crate::plot::{PALETTE, Panel, Point, Series};

/// Writes the report page to `path`.
pub fn write(report: &LoadReport, path: &Path) -> anyhow::Result<()> {
    std::fs::write(path, page(report)?)?;
    Ok(())
}

/// The time series, as drawn on the page.
pub fn charts(report: &LoadReport) -> Vec<Panel> {
    let series = |name: &str, color: usize, y: &dyn Fn(usize) -> f64| Series {
        name: name.to_owned(),
        color: PALETTE[color],
        points: (0..report.timeline.len())
            .map(|i| Point::at(report.timeline[i].t_s, y(i)))
            .collect(),
    };
    let t = &report.timeline;
    let panel = |title: &str, y_label: &str, series: Vec<Series>| Panel {
        title: title.to_owned(),
        x_label: "SECONDS".to_owned(),
        y_label: y_label.to_owned(),
        log_x: false,
        log_y: false,
        series,
    };
    vec![
        panel(
            "FRAMES PER SECOND",
            "FRAMES",
            vec![
                series("ANSWERED", 0, &|i| t[i].answered as f64),
                series("SENT", 1, &|i| t[i].sent as f64),
            ],
        ),
        panel(
            "LATENCY",
            "MS",
            vec![
                series("P50", 0, &|i| t[i].p50_ms),
                series("P95", 4, &|i| t[i].p95_ms),
                series("P99", 1, &|i| t[i].p99_ms),
                series("CO P99", 3, &|i| t[i].co_p99_ms),
            ],
        ),
        panel(
            "LOSS",
            "FRACTION UNANSWERED",
            vec![series("LOSS", 1, &|i| t[i].loss)],
        ),
    ]
}

/// The charts as a PNG.
pub fn charts_png(report: &LoadReport) -> anyhow::Result<Vec<u8>> {
    let mut png = Vec::new();
    crate::plot::draw(&charts(report))
        .write_to(&mut Cursor::new(&mut png), image::ImageFormat::Png)?;
    Ok(png)
}

fn page(report: &LoadReport) -> anyhow::Result<String> {
    let png = base64::engine::general_purpose::STANDARD.encode(charts_png(report)?);
    let mut h = String::new();
    h.push_str(&format!(
        "<!doctype html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">\
         <title>mrdome load: {url}</title>\n<style>{STYLE}</style></head><body>\n\
         <h1>mrdome load</h1>\n<p>Against <code>{url}</code>: {clients} client(s), {secs:.1} s.</p>\n",
        url = escape(&report.url),
        clients = report.clients.len(),
        secs = report.generator.run_s,
    ));
    if !report.thresholds.is_empty() {
        h.push_str(
            "<h2>Thresholds</h2>\n<table><tr><th>threshold</th><th>value</th><th></th></tr>\n",
        );
        for t in &report.thresholds {
            let (class, verdict) = if t.met {
                ("met", "met")
            } else {
                ("broken", "broken")
            };
            h.push_str(&format!(
                "<tr class=\"{class}\"><td><code>{}</code></td><td>{} = {:.4}</td><td>{verdict}</td></tr>",
                escape(&t.threshold),
                escape(&t.metric),
                t.value
            ));
            h.push('\n');
        }
        h.push_str("</table>\n");
    }
    h.push_str(&format!(
        "<h2>Over time</h2>\n<img alt=\"frames per second, latency and loss over the run\" \
         src=\"data:image/png;base64,{png}\">\n"
    ));
    h.push_str(
        "<h2>Clients</h2>\n<table><tr><th>client</th><th>sent</th><th>answered</th>\
                <th>loss</th><th>fps</th><th>p50 ms</th><th>p95 ms</th><th>p99 ms</th>\
                <th>max ms</th><th>co p99 ms</th><th>errors</th></tr>\n",
    );
    for c in report.clients.iter().chain(std::iter::once(&report.total)) {
        client_row(&mut h, c);
    }
    h.push_str(&format!(
        "</table>\n<p>Frames per second per client: slowest {:.2}, mean {:.2}. \
         <em>co</em>: every frame sent, an unanswered one counted until the next answer \
         (coordinated omission included).</p>",
        report.fps_min, report.fps_mean
    ));
    h.push('\n');
    if !report.total.stages_ms.is_empty() {
        h.push_str(
            "<h2>Server stages</h2>\n<p>From the rendered-frame headers.</p>\n\
                    <table><tr><th>stage</th><th>mean ms</th><th>p50 ms</th><th>p99 ms</th></tr>\n",
        );
        for (stage, s) in &report.total.stages_ms {
            h.push_str(&format!(
                "<tr><td>{}</td><td>{:.2}</td><td>{:.2}</td><td>{:.2}</td></tr>",
                escape(stage),
                s.mean,
                s.p50,
                s.p99
            ));
            h.push('\n');
        }
        h.push_str("</table>\n");
    }
    let g = &report.generator;
    h.push_str(&format!(
        "<h2>Generator</h2>\n<p>{} process(es). {} frames prepared before the run in {:.2} s \
         ({:.2} CPU s). During the run: {:.2} CPU s over {:.1} s, {:.3} ms per frame sent.</p>",
        g.agents,
        g.prepared_frames,
        g.prepare_s,
        g.prepare_cpu_s,
        g.cpu_s,
        g.run_s,
        g.cpu_ms_per_frame
    ));
    h.push('\n');
    if !report.total.errors.is_empty() {
        h.push_str("<h2>Errors</h2>\n<ul>\n");
        for e in &report.total.errors {
            h.push_str(&format!("<li>{}</li>\n", escape(e)));
        }
        h.push_str("</ul>\n");
    }
    h.push_str("</body></html>\n");
    Ok(h)
}

fn client_row(h: &mut String, c: &ClientReport) {
    let l = &c.latency_ms;
    h.push_str(&format!(
        "<tr><td>{}</td><td>{}</td><td>{}</td><td>{:.3}</td><td>{:.2}</td><td>{:.1}</td>\
         <td>{:.1}</td><td>{:.1}</td><td>{:.1}</td><td>{:.1}</td><td>{}</td></tr>",
        escape(&c.name),
        c.sent,
        c.received,
        c.loss,
        c.fps,
        l.p50,
        l.p95,
        l.p99,
        l.max,
        c.co_latency_ms.p99,
        c.errors.len()
    ));
    h.push('\n');
}

const STYLE: &str = "body{font-family:sans-serif;margin:2em;max-width:1750px}\
table{border-collapse:collapse;margin:0.5em 0}td,th{border:1px solid #ccc;padding:0.2em 0.6em;\
text-align:right}td:first-child,th:first-child{text-align:left}tr.met td{background:#e6f4e6}\
tr.broken td{background:#fbe3e3}img{max-width:100%}";

/// `text` safe inside HTML text and attribute values.
fn escape(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use super::*;
    use crate::load::record::ClientRecord;
    use crate::load::report::GeneratorReport;
    use crate::load::threshold::Threshold;

    #[test]
    fn the_page_stands_alone_and_escapes_what_clients_are_called() -> anyhow::Result<()> {
        let mut r = ClientRecord::named("<b>&");
        r.active_s = 3.0;
        for i in 0..30 {
            r.sent += 1;
            r.second(Duration::from_millis(i * 100)).sent += 1;
            let l = Duration::from_millis(20 + i);
            r.answered(Duration::from_millis(i * 100), l, l);
        }
        let mut report = LoadReport::of("ws://127.0.0.1:1/ws", &[r], GeneratorReport::default());
        let t: Threshold = "p99_ms<10".parse().map_err(anyhow::Error::msg)?;
        report.thresholds = vec![t.check(&report)];
        let html = page(&report)?;
        assert!(html.contains("&lt;b&gt;&amp;"));
        assert!(!html.contains("<b>&"));
        assert!(html.contains("class=\"broken\""));
        assert!(html.contains("src=\"data:image/png;base64,iVBOR"));
        assert!(!html.contains("http://") && !html.contains("https://"));
        assert_eq!(charts(&report)[0].series[0].points.len(), 3);
        Ok(())
    }
}
