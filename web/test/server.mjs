// What the browser tests and the browser benchmark share: a `mrdome serve` of their own on a
// free port, with a session whose operator and display have tokens, and Chromium with a fake
// camera that plays the real green-screen frame.

import { spawn, execFileSync } from 'node:child_process';
import { existsSync, writeFileSync } from 'node:fs';
import { createServer } from 'node:net';
import { join, resolve } from 'node:path';
import { fileURLToPath } from 'node:url';

export const root = fileURLToPath(new URL('../../', import.meta.url));
export const CHROMIUM = process.env.MRDOME_CHROMIUM ?? '/usr/bin/chromium';
// A relative MRDOME_BIN is taken from the repository's root, as the README's command gives it.
export const BINARY = resolve(root, process.env.MRDOME_BIN ?? 'target/release/mrdome');
export const GREENSCREEN = join(root, '../shared/data/greenscreen/greenscreen.jpg');
export const OPERATOR = 'operator-secret';
export const DISPLAY = 'display-secret';
/** The `demo` session's dome: its eye level with the bunny's middle, 2 m before it, and a
 * field of view past 180 degrees, so that the bunny is on the horizon inside the disc. */
export const DOME = { size: 512, fov: 210, eye: [0, 0.385, 2.0] };
/** The `kiosk` session's visitor token: only it, or a minted one, joins there. */
export const VISITOR = 'visitor-secret';

/** What the browser tests need and this machine lacks, in words. */
export async function missing() {
  const lacking = [
    [CHROMIUM, 'Chromium (Debian package chromium; deploy/install-deps.sh installs it)'],
    [BINARY, `the mrdome binary ${BINARY} (cargo build --release -p mrdome, or MRDOME_BIN)`],
    [GREENSCREEN, 'the green-screen frame in ../shared/data'],
  ].filter(([path]) => !existsSync(path)).map(([, what]) => what);
  try {
    await import('playwright-core');
  } catch {
    lacking.push('playwright-core (npm ci --prefix web)');
  }
  return lacking;
}

/** A free TCP port of 127.0.0.1. */
export async function freePort() {
  return new Promise((resolve, reject) => {
    const probe = createServer();
    probe.once('error', reject);
    probe.listen(0, '127.0.0.1', () => {
      const { port } = probe.address();
      probe.close(() => resolve(port));
    });
  });
}

/**
 * A configuration in `work` for a server on `port` (the default scene; a session `demo` open to
 * visitors, with operator and display tokens and a dome (`DOME`), and a locked one, `kiosk`, with the same operator
 * token; their data in `work`), and the fake camera's file. Returns the
 * configuration's path and the camera's.
 */
export function prepare(work, port) {
  const config = join(work, 'mrdome.toml');
  writeFileSync(config, [
    `listen = "127.0.0.1:${port}"`,
    `scene = ${JSON.stringify(join(root, 'scenes/demo-dome.json'))}`,
    `data = ${JSON.stringify(join(work, 'data'))}`,
    '[[sessions]]',
    'name = "demo"',
    `operator_token = "${OPERATOR}"`,
    `display_token = "${DISPLAY}"`,
    '[sessions.dome]',
    `size = ${DOME.size}`,
    `fov_degrees = ${DOME.fov}`,
    `eye = ${JSON.stringify(DOME.eye)}`,
    'fps = 10',
    '[[sessions]]',
    'name = "kiosk"',
    `token = "${VISITOR}"`,
    `operator_token = "${OPERATOR}"`,
    '',
  ].join('\n'));
  // Y4M, which Chromium's fake device plays exactly (its MJPEG reader gave blank frames in
  // Debian's Chromium 156).
  const camera = join(work, 'camera.y4m');
  execFileSync('ffmpeg', ['-v', 'error', '-y', '-loop', '1', '-i', GREENSCREEN, '-t', '0.2', '-r', '30', '-pix_fmt', 'yuv420p', '-f', 'yuv4mpegpipe', camera]);
  return { config, camera };
}

/** `mrdome serve --config CONFIG`, once `/readyz` answers at `origin`; `stop()` ends it with SIGTERM. */
export async function startServer(config, origin) {
  const child = spawn(BINARY, ['serve', '--config', config], { cwd: root, stdio: ['ignore', 'ignore', 'pipe'] });
  let log = '';
  child.stderr.on('data', (d) => { log = (log + d).slice(-4000); });
  const exited = new Promise((resolve) => child.once('exit', resolve));
  const deadline = Date.now() + 120000;
  for (;;) {
    if (child.exitCode !== null) throw new Error(`mrdome serve exited with ${child.exitCode}:\n${log}`);
    try {
      const answer = await fetch(`${origin}/readyz`);
      if (answer.ok) break;
    } catch {
      // not listening yet
    }
    if (Date.now() > deadline) {
      child.kill('SIGKILL');
      throw new Error(`mrdome serve was not ready within 120 s:\n${log}`);
    }
    await new Promise((r) => setTimeout(r, 200));
  }
  return {
    child,
    async stop() {
      if (child.exitCode === null) child.kill('SIGTERM');
      await exited;
    },
  };
}

/** Headless Chromium whose camera plays `camera`. */
export async function launchBrowser(camera) {
  const { chromium } = await import('playwright-core');
  return chromium.launch({
    executablePath: CHROMIUM,
    args: ['--no-sandbox', '--use-fake-ui-for-media-stream', '--use-fake-device-for-media-stream', `--use-file-for-fake-video-capture=${camera}`, '--autoplay-policy=no-user-gesture-required'],
  });
}
