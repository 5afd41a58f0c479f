// The browser client's frame rate and latency beside the Rust client's, in one run: a server of
// its own, then rounds of the visitor page (headless Chromium, fake camera, one frame in flight)
// and `mrdome load --one-in-flight` at the same size and frame rate, taking turns at going
// first. Usage: npm --prefix web run bench [-- --rounds N --seconds S --fps F]

import { execFileSync } from 'node:child_process';
import { mkdtempSync, readFileSync, rmSync } from 'node:fs';
import { cpus, tmpdir } from 'node:os';
import { join } from 'node:path';
import { parseArgs } from 'node:util';

import { BINARY, freePort, launchBrowser, missing, prepare, root, startServer } from '../test/server.mjs';

const { values } = parseArgs({ options: { rounds: { type: 'string', default: '3' }, seconds: { type: 'string', default: '20' }, fps: { type: 'string', default: '30' } } });
const rounds = Number(values.rounds);
const seconds = Number(values.seconds);
const fps = Number(values.fps);
const lacking = await missing();
if (lacking.length) {
  console.error(`the browser benchmark needs ${lacking.join(', ')}`);
  process.exit(2);
}

const median = (xs) => {
  const s = [...xs].sort((a, b) => a - b);
  return s.length % 2 ? s[(s.length - 1) / 2] : (s[s.length / 2 - 1] + s[s.length / 2]) / 2;
};
const percentile = (xs, p) => [...xs].sort((a, b) => a - b)[Math.min(xs.length - 1, Math.floor((p / 100) * xs.length))];

const work = mkdtempSync(join(tmpdir(), 'mrdome-browser-bench-'));
const port = await freePort();
const origin = `http://127.0.0.1:${port}`;
const { config, camera } = prepare(work, port);
const server = await startServer(config, origin);
const browser = await launchBrowser(camera);
const adapter = (await (await fetch(`${origin}/readyz`)).text()).trim();

/** The visitor page for `seconds`, after it has drawn its first frames. */
async function browserRun() {
  const context = await browser.newContext({ viewport: { width: 1280, height: 720 } });
  const page = await context.newPage();
  await page.goto(`${origin}/?name=bench&fps=${fps}&station=1,1.3,2.6`);
  await page.waitForFunction(() => window.mrdome?.drawn >= 5, null, { timeout: 60000 });
  const result = await page.evaluate((ms) => new Promise((resolve) => {
    const latencies = [];
    const renders = [];
    const listener = (e) => {
      latencies.push(e.latencyMs);
      renders.push(e.frame.stages.render / 1000);
    };
    window.mrdome.client.addEventListener('frame', listener);
    setTimeout(() => {
      window.mrdome.client.removeEventListener('frame', listener);
      resolve({ latencies, renders, size: [window.mrdome.lastFrame.width, window.mrdome.lastFrame.height] });
    }, ms);
  }), seconds * 1000);
  await context.close();
  return {
    fps: result.latencies.length / seconds,
    p50: percentile(result.latencies, 50),
    p90: percentile(result.latencies, 90),
    render: result.renders.reduce((a, b) => a + b, 0) / result.renders.length,
    size: result.size,
  };
}

/** `mrdome load`, one client at the same size and rate, one frame in flight. */
function rustRun([width, height]) {
  const out = execFileSync(BINARY, ['load', '--url', `ws://127.0.0.1:${port}/ws`, '--clients', '1', '--seconds', String(seconds), '--fps', String(fps), '--size', `${width}x${height}`, '--one-in-flight', '--json'], { cwd: root, stdio: ['ignore', 'pipe', 'ignore'] });
  const report = JSON.parse(out.toString());
  return { fps: report.total.fps, p50: report.total.latency_ms.p50, p90: report.total.latency_ms.p90, render: report.total.stages_ms.render.mean };
}

const rows = [];
try {
  let size = [640, 360];
  for (let round = 1; round <= rounds; round += 1) {
    const browserFirst = round % 2 === 1;
    process.stderr.write(`round ${round} of ${rounds}: ${browserFirst ? 'browser, then mrdome load' : 'mrdome load, then browser'} (${seconds} s each)\n`);
    let b;
    let r;
    if (browserFirst) {
      b = await browserRun();
      size = b.size;
      r = rustRun(size);
    } else {
      r = rustRun(size);
      b = await browserRun();
    }
    rows.push({ round, b, r });
  }
} finally {
  await browser.close();
  await server.stop();
  rmSync(work, { recursive: true, force: true });
}

const f = (x, d = 1) => x.toFixed(d);
const commit = execFileSync('git', ['rev-parse', '--short', 'HEAD'], { cwd: root }).toString().trim();
const cpu = readFileSync('/proc/cpuinfo', 'utf8').match(/model name\s*:\s*(.*)/)?.[1] ?? 'unknown CPU';
console.log(`commit ${commit}; ${cpus().length} cores (${cpu}); ${adapter}; 1 client, ${fps} fps asked, ${seconds} s a run, one frame in flight`);
console.log('');
console.log('| round | browser fps | browser p50 / p90 ms | browser server render ms | mrdome load fps | mrdome load p50 / p90 ms | mrdome load server render ms | fps ratio |');
console.log('|---|---:|---:|---:|---:|---:|---:|---:|');
for (const { round, b, r } of rows) {
  console.log(`| ${round} | ${f(b.fps)} | ${f(b.p50)} / ${f(b.p90)} | ${f(b.render)} | ${f(r.fps)} | ${f(r.p50)} / ${f(r.p90)} | ${f(r.render)} | ${f(b.fps / r.fps, 3)} |`);
}
console.log('');
console.log(`median: browser ${f(median(rows.map((x) => x.b.fps)))} fps, p50 ${f(median(rows.map((x) => x.b.p50)))} ms; mrdome load ${f(median(rows.map((x) => x.r.fps)))} fps, p50 ${f(median(rows.map((x) => x.r.p50)))} ms; fps ratio ${f(median(rows.map((x) => x.b.fps / x.r.fps)), 3)}`);
