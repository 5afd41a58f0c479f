// The three pages in headless Chromium against a real `mrdome serve` (the release binary, on
// whatever Vulkan device is present: lavapipe in CI), with a fake camera that plays a real
// green-screen frame. Every page load fails the test if it asks anything of another origin.
//
// Needs Debian's `chromium` and the `mrdome` binary (`MRDOME_BIN`, else
// `target/release/mrdome`; the README's test command makes both). Where either is missing the tests skip with the reason, except under CI=true.
// MRDOME_SCREENSHOTS=DIR also saves a screenshot of each page there.

import { test, before, after, afterEach } from 'node:test';
import assert from 'node:assert/strict';
import { mkdtempSync, rmSync } from 'node:fs';
import { tmpdir } from 'node:os';
import { join } from 'node:path';

import { DISPLAY, DOME, OPERATOR, freePort, launchBrowser, missing, prepare, startServer } from './server.mjs';

const SCREENSHOTS = process.env.MRDOME_SCREENSHOTS;
const lacking = await missing();
if (lacking.length && process.env.CI === 'true') throw new Error(`the browser tests need ${lacking.join(', ')}`);
const skip = lacking.length ? `skipped: no ${lacking.join(', no ')}` : false;

const DEG = Math.PI / 180;
let work;
let origin;
let config;
let server;
let browser;
const outside = [];

async function stopServer() {
  await server?.stop();
  server = null;
}

before(async () => {
  if (skip) return;
  work = mkdtempSync(join(tmpdir(), 'mrdome-browser-'));
  const port = await freePort();
  origin = `http://127.0.0.1:${port}`;
  const prepared = prepare(work, port);
  config = prepared.config;
  server = await startServer(config, origin);
  browser = await launchBrowser(prepared.camera);
});

after(async () => {
  await browser?.close();
  await stopServer();
  if (work) rmSync(work, { recursive: true, force: true });
});

const contexts = new Set();

// Whatever a test leaves open is closed before the next, so that its users leave the session.
afterEach(async () => {
  for (const context of contexts) await context.close();
  contexts.clear();
});

/** A page in a context of its own that records (and refuses) any request to another origin. */
async function open(path) {
  const context = await browser.newContext({ viewport: { width: 1280, height: 720 } });
  contexts.add(context);
  await context.route('**/*', (route) => {
    const url = route.request().url();
    if (new URL(url).origin === origin) return route.continue();
    outside.push(url);
    return route.abort();
  });
  // Anything the content security policy blocks is an error of the page.
  await context.addInitScript(() => {
    document.addEventListener('securitypolicyviolation', (e) => {
      throw new Error(`blocked by the content security policy: ${e.violatedDirective} ${e.blockedURI}`);
    });
  });
  const page = await context.newPage();
  const errors = [];
  page.on('pageerror', (err) => errors.push(err.message));
  page.on('console', (message) => {
    if (message.type() === 'error') errors.push(`console: ${message.text()}`);
  });
  await page.goto(`${origin}${path}`);
  page.errors = errors;
  return page;
}

async function until(page, predicate, arg, what, timeout = 30000) {
  try {
    await page.waitForFunction(predicate, arg, { timeout, polling: 100 });
  } catch (err) {
    const state = await page.evaluate(() => JSON.stringify({ state: window.mrdome?.state, stats: window.mrdome?.stats, error: window.mrdome?.lastError, close: window.mrdome?.lastClose }));
    throw new Error(`${what}: not within ${timeout} ms (${state}; page errors: ${page.errors.join('; ') || 'none'})`);
  }
}

/** Where a world point lands in a camera of `pose` (f64, as PROTOCOL.md projects). */
function project(pose, point) {
  const d = point.map((c, i) => c - pose.position[i]);
  const [qx, qy, qz, qw] = pose.orientation;
  // Rotate by the conjugate: world to camera.
  const q = [-qx, -qy, -qz, qw];
  const t = [2 * (q[1] * d[2] - q[2] * d[1]), 2 * (q[2] * d[0] - q[0] * d[2]), 2 * (q[0] * d[1] - q[1] * d[0])];
  const c = [
    d[0] + q[3] * t[0] + (q[1] * t[2] - q[2] * t[1]),
    d[1] + q[3] * t[1] + (q[2] * t[0] - q[0] * t[2]),
    d[2] + q[3] * t[2] + (q[0] * t[1] - q[1] * t[0]),
  ];
  const { fx, fy, cx, cy } = pose.intrinsics;
  return [cx + (fx * c[0]) / -c[2], cy - (fy * c[1]) / -c[2]];
}

/** The mean colour of a (2r+1)-pixel square of the last rendered frame, and of the camera frame. */
async function patch(page, [u, v], r = 6) {
  return page.evaluate(([u0, v0, r0]) => {
    const mean = (image) => {
      const sum = [0, 0, 0];
      let n = 0;
      for (let y = Math.round(v0) - r0; y <= Math.round(v0) + r0; y += 1) {
        for (let x = Math.round(u0) - r0; x <= Math.round(u0) + r0; x += 1) {
          const i = 4 * (y * image.width + x);
          for (let c = 0; c < 3; c += 1) sum[c] += image.data[i + c];
          n += 1;
        }
      }
      return sum.map((s) => s / n);
    };
    return { view: mean(window.mrdome.viewPixels()), camera: mean(window.mrdome.cameraPixels()) };
  }, [u, v, r]);
}

const distance = (a, b) => Math.max(...a.map((x, i) => Math.abs(x - b[i])));

/** The last rendered frame's pixels in a (2r+1)-pixel square. */
async function pixels(page, [u, v], r) {
  return page.evaluate(([u0, v0, r0]) => {
    const image = window.mrdome.viewPixels();
    const out = [];
    for (let y = Math.round(v0) - r0; y <= Math.round(v0) + r0; y += 1) {
      for (let x = Math.round(u0) - r0; x <= Math.round(u0) + r0; x += 1) {
        const i = 4 * (y * image.width + x);
        out.push(image.data[i], image.data[i + 1], image.data[i + 2]);
      }
    }
    return out;
  }, [u, v, r]);
}

/** The mean absolute difference of two pixel lists, in levels. */
const meanChange = (a, b) => a.reduce((sum, x, i) => sum + Math.abs(x - b[i]), 0) / a.length;

/** The bunny's centre: on the floor at the dome's centre, 0.77 m tall (scenes/demo-dome.json). */
const BUNNY = [0, 0.385, 0];
/** Plain cloth in the camera frame, far from the person and the bunny. */
const CLOTH = [600, 60];
/** The person's shirt in the camera frame. */
const SHIRT = [300, 125];

async function visitor(query) {
  const page = await open(`/?${query}`);
  await until(page, () => window.mrdome?.state === 'joined' && window.mrdome.drawn >= 3, null, 'the visitor joins and draws frames');
  return page;
}

test('the visitor page joins, streams for 10 s, and shows the virtual scene where the cloth was', { skip }, async (t) => {
  // A station 1 m to the right of the entrance puts the bunny beside the person, on cloth.
  const page = await visitor('name=Ann&station=1,1.3,2.6');
  const before = await page.evaluate(() => window.mrdome.stats.received);
  await page.waitForTimeout(10000);
  const stats = await page.evaluate(() => ({ ...window.mrdome.stats, frame: window.mrdome.lastFrame, decoder: window.mrdome.decoder, encoding: window.mrdome.encoding, pose: window.mrdome.sentPose }));
  assert.ok(stats.received - before >= 20, `frames in 10 s: ${stats.received - before}`);
  assert.equal(stats.encoding, 'jpeg', 'Chromium encodes JPEG');
  assert.equal(stats.frame.width, 640);
  const bunny = project(stats.pose, BUNNY);
  const at = await patch(page, bunny);
  const cloth = await patch(page, CLOTH);
  const shirt = await patch(page, SHIRT);
  assert.ok(distance(at.view, at.camera) > 40, `the bunny at ${bunny} replaces the cloth: ${at.view} vs camera ${at.camera}`);
  assert.ok(distance(at.view, cloth.view) > 12, `the bunny stands out from the backdrop: ${at.view} vs ${cloth.view}`);
  assert.ok(distance(cloth.view, cloth.camera) > 40, `the cloth is keyed away: ${cloth.view} vs ${cloth.camera}`);
  assert.ok(distance(shirt.view, shirt.camera) < 40, `the person stays: ${shirt.view} vs ${shirt.camera}`);
  t.diagnostic(`${stats.received - before} frames in 10 s; bunny vs camera ${distance(at.view, at.camera).toFixed(0)}, vs backdrop ${distance(at.view, cloth.view).toFixed(0)}; cloth vs camera ${distance(cloth.view, cloth.camera).toFixed(0)}; shirt vs camera ${distance(shirt.view, shirt.camera).toFixed(0)} levels`);
  assert.deepEqual(page.errors, []);
  if (SCREENSHOTS) await page.screenshot({ path: join(SCREENSHOTS, 'visitor.png') });
  assert.deepEqual(page.errors, []);
  await page.context().close();
});

test('an injected DeviceOrientationEvent turns the view as the f64 pose says', { skip }, async (t) => {
  const page = await visitor('name=Turner&station=1,1.3,2.6');
  const ahead = await page.evaluate(() => window.mrdome.sentPose);
  assert.deepEqual(ahead.orientation, [0, 0, 0, 1], 'upright, the window faces its station\'s heading');
  // Turn 15 degrees to the right (alpha counts counter-clockwise seen from above).
  await page.evaluate(() => window.dispatchEvent(new DeviceOrientationEvent('deviceorientation', { alpha: -15, beta: 90, gamma: 0 })));
  const sequence = await page.evaluate(() => window.mrdome.client.sequence);
  await until(page, (s) => window.mrdome.lastFrame?.sequence > s + 2, sequence, 'frames after the turn');
  const turned = await page.evaluate(() => window.mrdome.sentPose);
  const expected = [0, Math.sin((-15 * DEG) / 2), 0, Math.cos((-15 * DEG) / 2)];
  turned.orientation.forEach((c, i) => assert.ok(Math.abs(c - expected[i]) < 1e-6, `orientation ${turned.orientation} vs ${expected}`));
  assert.equal(await page.evaluate(() => window.mrdome.orientationSource), 'deviceorientation');
  const before = project(ahead, BUNNY);
  const after = project(turned, BUNNY);
  assert.ok(before[0] - after[0] > 80, `the bunny moves left in the image: ${before} to ${after}`);
  const cloth = await patch(page, CLOTH);
  const now = await patch(page, after);
  const was = await patch(page, before);
  assert.ok(distance(now.view, cloth.view) > 12, `the bunny is where the turned pose puts it (${after}): ${now.view} vs backdrop ${cloth.view}`);
  t.diagnostic(`bunny from ${before.map((x) => x.toFixed(0))} to ${after.map((x) => x.toFixed(0))}; there vs backdrop ${distance(now.view, cloth.view).toFixed(0)}, old place vs backdrop ${distance(was.view, cloth.view).toFixed(0)} levels`);
  assert.ok(distance(was.view, cloth.view) < 12 || distance(was.view, was.camera) < 40, `and gone from where it was (${before}): ${was.view}`);
  assert.deepEqual(page.errors, []);
  await page.context().close();
});

test('the calibration button sends calibrate_key and shows the answer', { skip }, async () => {
  const page = await visitor('name=Calibrator');
  await page.click('#calibrate');
  await until(page, () => document.getElementById('key-answer').dataset.outcome !== 'waiting', null, 'an answer to calibrate_key');
  const outcome = await page.evaluate(() => ({ outcome: document.getElementById('key-answer').dataset.outcome, text: document.getElementById('key-answer').textContent, key: window.mrdome.lastKey }));
  assert.equal(outcome.outcome, 'calibrated', outcome.text);
  assert.equal(outcome.key.calibrated, true);
  const rgb = [1, 3, 5].map((i) => parseInt(outcome.key.key_color.slice(i, i + 2), 16));
  assert.ok(distance(rgb, [58, 210, 65]) < 40, `the cloth's colour: ${outcome.key.key_color}`);
  assert.match(outcome.text, /calibrated: key colour #/);
  assert.deepEqual(page.errors, []);
  await page.context().close();
});

/** Where a direction from the dome eye lands in the domemaster (f64, untilted): the zenith at
 * the centre, the angle from it linear out to half the field of view at the rim, ahead (-z) at
 * the bottom and +x to the right. */
function domePixel([x, y, z]) {
  const radius = DOME.size / 2;
  const theta = Math.acos(y / Math.hypot(x, y, z));
  const r = (theta / ((DOME.fov / 2) * DEG)) * radius;
  const across = Math.hypot(x, z);
  return across === 0 ? [radius, radius] : [radius + (r * x) / across, radius + (r * -z) / across];
}

test('the display page joins with the display token and shows the dome\'s frames, and says so when the token is wrong', { skip }, async (t) => {
  const page = await open(`/display?session=demo&token=${DISPLAY}`);
  await until(page, () => window.mrdome?.state === 'joined', null, 'the display joins');
  assert.equal(await page.evaluate(() => window.mrdome.role), 'display');
  await until(page, () => window.mrdome.drawn >= 3, null, 'dome frames drawn');
  const frame = await page.evaluate(() => window.mrdome.lastFrame);
  assert.deepEqual([frame.width, frame.height], [DOME.size, DOME.size]);
  assert.ok(frame.sequence >= 3);
  // The bunny on the horizon ahead, the backdrop at the zenith, black outside the disc.
  const colour = (at) => page.evaluate(([u, v]) => {
    const image = window.mrdome.viewPixels();
    const sum = [0, 0, 0];
    for (let y = Math.round(v) - 3; y <= Math.round(v) + 3; y += 1) {
      for (let x = Math.round(u) - 3; x <= Math.round(u) + 3; x += 1) {
        for (let c = 0; c < 3; c += 1) sum[c] += image.data[4 * (y * image.width + x) + c];
      }
    }
    return sum.map((s) => s / 49);
  }, at);
  const bunnyAt = domePixel(BUNNY.map((c, i) => c - DOME.eye[i]));
  const bunny = await colour(bunnyAt);
  const zenith = await colour(domePixel([0, 1, 0]));
  const corner = await colour([6, 6]);
  t.diagnostic(`dome frame ${frame.sequence}: bunny at ${bunnyAt.map((c) => c.toFixed(0))} ${bunny.map((c) => c.toFixed(0))}, zenith ${zenith.map((c) => c.toFixed(0))}, corner ${corner.map((c) => c.toFixed(0))}`);
  assert.ok(distance(bunny, zenith) > 12, `the bunny where the f64 domemaster puts it: ${bunny} vs the backdrop ${zenith}`);
  assert.ok(Math.max(...zenith) > 20, `the backdrop is drawn: ${zenith}`);
  assert.ok(Math.max(...corner) < 8, `outside the disc is black: ${corner}`);
  assert.ok(await page.isHidden('#status'), 'the status line gives way to the dome');
  if (SCREENSHOTS) await page.screenshot({ path: join(SCREENSHOTS, 'display.png') });
  assert.deepEqual(page.errors, []);
  await page.context().close();

  // In an open session a wrong token gives a visitor: the display leaves, and tries again later.
  const refused = await open('/display?session=demo&token=wrong');
  await until(refused, () => window.mrdome?.state === 'stopped', null, 'a token that is not the display token');
  assert.match(await refused.textContent('#status'), /not the session's display token.*trying again in 30 s/);
  assert.deepEqual(refused.errors, []);
  await refused.context().close();
});

test('the console lists two users, moves a light that changes a visitor\'s frame, removes a user and mints a kiosk link', { skip }, async (t) => {
  const ann = await visitor('name=Ann&key=%2300c83c&station=1,1.3,2.6');
  const bob = await visitor('name=Bob&key=%230050ff');
  const console = await open(`/console#token=${OPERATOR}`);
  await until(console, () => [...document.querySelectorAll('#users tbody tr')].map((r) => r.textContent).join(' ').includes('Bob') && document.querySelectorAll('#users tbody tr').length === 2, null, 'two users listed');
  const names = await console.$$eval('#users tbody tr td:nth-child(2)', (cells) => cells.map((c) => c.textContent).sort());
  assert.deepEqual(names, ['Ann', 'Bob']);

  // A new light, then dragged 2 m to the left on the top view.
  await console.click('#add-light');
  await until(console, () => document.querySelector('#top [data-light="lamp-1"]'), null, 'the new light on the top view');
  // Its fields: a brighter light, saved through the editor.
  await console.fill('#light-editor input[name=intensity]', '20');
  await console.click('#light-editor button[type=submit]');
  await until(console, () => window.mrdome.lights.find((x) => x.id === 'lamp-1')?.intensity === 20, null, 'the edited light saved');
  await ann.waitForTimeout(2500);
  const pose = await ann.evaluate(() => window.mrdome.sentPose);
  const bunny = project(pose, BUNNY);
  const still = await pixels(ann, bunny, 12);
  await ann.waitForTimeout(1000);
  const stillLater = await pixels(ann, bunny, 12);
  const noise = meanChange(still, stillLater);
  const light = await console.$('#top [data-light="lamp-1"] circle');
  await light.scrollIntoViewIfNeeded();
  const box = await light.boundingBox();
  const metre = (await console.$eval('#top', (svg) => svg.getBoundingClientRect().width / svg.viewBox.baseVal.width));
  await console.mouse.move(box.x + box.width / 2, box.y + box.height / 2);
  await console.mouse.down();
  await console.mouse.move(box.x + box.width / 2 - metre, box.y + box.height / 2, { steps: 5 });
  await console.mouse.move(box.x + box.width / 2 - 2 * metre, box.y + box.height / 2 - metre, { steps: 5 });
  await console.mouse.up();
  await until(console, () => {
    const l = window.mrdome.lights.find((x) => x.id === 'lamp-1');
    return l && l.position[0] < -1.5;
  }, null, 'the light saved where it was dropped');
  const moved = await console.evaluate(() => window.mrdome.lights.find((x) => x.id === 'lamp-1').position);
  assert.ok(Math.abs(moved[0] + 2) < 0.2 && Math.abs(moved[2]) < 0.2 && moved[1] === 2, `dropped at ${moved}`);
  await ann.waitForTimeout(2500);
  const lit = await pixels(ann, bunny, 12);
  const change = meanChange(lit, stillLater);
  t.diagnostic(`moving the light changed the bunny by ${change.toFixed(1)} levels a pixel; standing still, ${noise.toFixed(1)}`);
  assert.ok(change > 3 * noise + 2, `the light's move changes Ann's bunny by ${change} levels a pixel (noise ${noise})`);

  // Remove Bob: his page says why and does not rejoin at once.
  const bobRow = console.locator('#users tbody tr', { hasText: 'Bob' });
  await bobRow.locator('button').click();
  await until(bob, () => window.mrdome.lastClose?.code === 4403, null, 'Bob is removed');
  assert.equal(await bob.evaluate(() => window.mrdome.state), 'waiting');
  assert.match(await bob.textContent('#status'), /removed/);
  await until(console, () => document.querySelectorAll('#users tbody tr').length === 1, null, 'one user left');

  // A kiosk link for the locked session: a QR code, and a link that joins once.
  // A real box and a captured polygon in the kiosk session, through the API: the console lists
  // each and draws its outline on the top view.
  for (const phantom of [
    { id: 'crate', kind: 'prop', box: { center: [1, 0.25, -1], size: [0.5, 0.5, 0.5], yaw_degrees: 30 } },
    { id: 'bench', kind: 'table', polygon: { pose: { position: [-1, 0.45, 0.5], orientation: [0, 0, 0, 1] }, points: [[0, 0, 0], [1, 0, 0], [1, 0, -0.4], [0, 0, -0.4]] } },
  ]) {
    const answer = await fetch(`${origin}/api/v1/sessions/kiosk/phantoms/${phantom.id}`, {
      method: 'PUT',
      headers: { authorization: `Bearer ${OPERATOR}`, 'content-type': 'application/json' },
      body: JSON.stringify({ phantom }),
    });
    assert.equal(answer.status, 200, await answer.text());
  }
  await console.selectOption('#session', 'kiosk');
  await until(console, () => window.mrdome.session === 'kiosk' && document.querySelectorAll('#users tbody tr').length === 0, null, 'the kiosk session, empty');
  await until(console, () => document.querySelector('#top polygon[data-phantom="crate"]') && document.querySelector('#top polygon[data-phantom="bench"]'), null, 'the box and the polygon on the top view');
  const listed = await console.$$eval('#phantoms li', (items) => items.map((i) => i.textContent));
  assert.ok(listed.includes('crate: box 0.5 x 0.5 x 0.5 m at (1, 0.25, -1)'), listed.join('; '));
  assert.ok(listed.includes('bench: table of 4 points at (-1.00, 0.45, 0.50)'), listed.join('; '));
  await console.fill('#kiosk input[name=station]', '0,1.3,2.6');
  await console.click('#kiosk button');
  await until(console, () => !document.getElementById('qr').hidden, null, 'the QR code');
  const minted = await console.evaluate(() => window.mrdome.minted);
  assert.match(minted.qr_svg, /<svg/);
  assert.ok(minted.link.startsWith(`${origin}/?session=kiosk&station=`), minted.link);
  assert.match(minted.link, /&token=/);
  if (SCREENSHOTS) await console.screenshot({ path: join(SCREENSHOTS, 'console.png'), fullPage: true });
  const kiosk = await open(minted.link.slice(origin.length));
  await until(kiosk, () => window.mrdome?.state === 'joined', null, 'the kiosk link joins');
  assert.equal(await kiosk.evaluate(() => window.mrdome.client.welcome.role), 'visitor');
  const again = await open(minted.link.slice(origin.length));
  await until(again, () => window.mrdome?.state === 'stopped', null, 'the used link is refused');
  assert.equal(await again.evaluate(() => window.mrdome.lastClose.code), 4401);
  assert.match(await again.textContent('#status'), /token is missing or wrong/);
  for (const page of [ann, bob, console, kiosk]) assert.deepEqual(page.errors, []);
  assert.ok(again.errors.every((e) => e.startsWith('console: ')), `only the refused socket's own console error: ${again.errors}`);
});

test('a server restart is survived by reconnecting', { skip }, async () => {
  const page = await visitor('name=Survivor');
  await stopServer();
  await until(page, () => window.mrdome.closes.includes(1001), null, 'the page sees the server go (1001)');
  server = await startServer(config, origin);
  const received = await page.evaluate(() => window.mrdome.stats.received);
  await until(page, (n) => window.mrdome.state === 'joined' && window.mrdome.stats.received > n + 5, received, 'frames again after the restart', 60000);
  assert.equal(await page.evaluate(() => window.mrdome.stats.connections), 2);
  assert.deepEqual(page.errors.filter((e) => !/WebSocket connection to .* failed/.test(e)), [], 'nothing but the refused reconnections');
});

test('no page asked anything of another origin', { skip }, () => {
  assert.deepEqual(outside, []);
});
