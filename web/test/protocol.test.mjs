// The protocol library without a browser: the binary headers against PROTOCOL.md's own
// examples, every message the server sent in the recording (web/test/fixtures), the client's
// connection rules against a scripted socket, and the pose against the DeviceOrientation
// specification's matrix in f64.

import { test } from 'node:test';
import assert from 'node:assert/strict';
import { readFileSync } from 'node:fs';
import { fileURLToPath } from 'node:url';

import {
  AMBIGUITY_NOT_MEASURED, AmbiguityWatch, CLOSE_CODES, ERROR_CODES, PALETTE, PixelFormat, ProtocolError, STAGES, decodeCameraHeader, decodeRenderedFrame,
  describeClose, describeError, encodeCameraFrame, hello, isJpeg, messages, output, parseServerMessage, poseProblem,
} from '../lib/protocol.js';
import { BACKOFF, MrdomeClient, backoffMs } from '../lib/client.js';
import { fromDeviceOrientation, fromViewerPose, intrinsics, rotate, station, verticalFov } from '../lib/pose.js';

const here = (path) => fileURLToPath(new URL(path, import.meta.url));
const protocolMd = readFileSync(here('../../client-protocol/PROTOCOL.md'), 'utf8');

/** The bytes of one of PROTOCOL.md's annotated hex examples. */
function example(marker) {
  const block = protocolMd.split(`<!-- ${marker} -->`)[1].split('```text')[1].split('```')[0];
  const bytes = [];
  for (const line of block.trim().split('\n')) {
    const hex = line.split('#')[0].split(':')[1];
    for (const b of hex.trim().split(/\s+/)) bytes.push(parseInt(b, 16));
  }
  return Uint8Array.from(bytes);
}

function jpegOf(length) {
  const payload = new Uint8Array(length);
  payload.set([0xff, 0xd8, 0xff, 0xe0]);
  return payload;
}

const examplePose = {
  position: [0, 1.5, 2.5],
  orientation: [0, 0, 0, 1],
  intrinsics: { fx: 415.5, fy: 415.5, cx: 320, cy: 240 },
};

test('a camera frame is byte for byte PROTOCOL.md\'s example', () => {
  const payload = jpegOf(48213);
  const message = encodeCameraFrame({
    sequence: 17, captureTimeUs: 1000000, pose: examplePose, format: PixelFormat.JPEG, width: 640, height: 480, payload,
  });
  assert.deepEqual(message.subarray(0, 84), example('camera-header-example'));
  assert.equal(message.length, 48297);
  const back = decodeCameraHeader(message);
  assert.equal(back.sequence, 17n);
  assert.deepEqual(back.pose, examplePose);
  assert.equal(back.payloadLength, 48213);
});

test('sequences and capture times past 2^53 survive as BigInts; others are refused', () => {
  const big = 2n ** 60n + 3n;
  const frame = { sequence: big, captureTimeUs: big + 2n, pose: examplePose, format: PixelFormat.RGBA8, width: 1, height: 1, payload: new Uint8Array(4) };
  const back = decodeCameraHeader(encodeCameraFrame(frame));
  assert.equal(back.sequence, big);
  assert.equal(back.captureTimeUs, big + 2n);
  for (const bad of [-1, NaN, 2n ** 64n]) {
    assert.throws(() => encodeCameraFrame({ ...frame, captureTimeUs: bad }), (e) => e.code === 'bad_header', String(bad));
  }
});

test('camera frames the server would refuse are refused here first, with the server\'s code', () => {
  const base = { sequence: 1, captureTimeUs: 1, pose: examplePose, format: PixelFormat.JPEG, width: 2, height: 2, payload: jpegOf(10) };
  const refused = (change, code) => assert.throws(() => encodeCameraFrame({ ...base, ...change }), (e) => e instanceof ProtocolError && e.code === code);
  refused({ width: 0 }, 'bad_dimensions');
  refused({ format: 3 }, 'bad_header');
  refused({ format: PixelFormat.RGBA8 }, 'payload_mismatch');
  refused({ payload: new Uint8Array([0x89, 0x50, 0x4e, 0x47]) }, 'payload_mismatch');
  refused({ pose: { ...examplePose, orientation: [0, 0, 0, 2] } }, 'bad_pose');
  refused({ pose: { ...examplePose, position: [NaN, 0, 0] } }, 'bad_pose');
  refused({ pose: { ...examplePose, intrinsics: { fx: 0, fy: 1, cx: 0, cy: 0 } } }, 'bad_pose');
  assert.equal(poseProblem(examplePose), null);
  assert.ok(isJpeg(jpegOf(4)));
  assert.ok(!isJpeg(new Uint8Array([0x89, 0x50, 0x4e, 0x47])));
});

test('PROTOCOL.md\'s rendered frame decodes to its annotations, and every check fails with its code', () => {
  const header = example('rendered-header-example');
  const message = new Uint8Array(header.length + 61440);
  message.set(header);
  message.set([0xff, 0xd8, 0xff], header.length);
  const frame = decodeRenderedFrame(message);
  assert.equal(frame.sequence, 17n);
  assert.equal(frame.captureTimeUs, 1000000n);
  assert.equal(frame.format, PixelFormat.JPEG);
  assert.equal(frame.width, 640);
  assert.equal(frame.height, 480);
  assert.deepEqual(frame.stages, { queue: 120, decode: 2900, upload: 310, render: 4100, readback: 650, encode: 3300 });
  assert.equal(frame.payload.length, 61440);
  assert.equal(frame.payload.byteOffset, message.byteOffset + 64, 'the payload is a view, not a copy');

  const broken = (edit, code) => {
    const copy = message.slice();
    const view = new DataView(copy.buffer);
    const out = edit(copy, view) ?? copy;
    assert.throws(() => decodeRenderedFrame(out), (e) => e.code === code, code);
  };
  broken((m) => m.subarray(0, 7), 'bad_header');
  broken((m) => { m[3] = 0x46; }, 'bad_header');
  broken((m, v) => v.setUint16(4, 2, true), 'unsupported_version');
  broken((m, v) => v.setUint16(6, 39, true), 'bad_header');
  broken((m) => { m[25] = 7; }, 'bad_header');
  broken((m) => { m[24] = 3; }, 'bad_header');
  broken((m, v) => v.setUint32(28, 0, true), 'bad_dimensions');
  broken((m, v) => v.setUint32(36, 61439, true), 'payload_mismatch');
  broken((m, v) => { m[24] = PixelFormat.RGBA8; }, 'payload_mismatch');
});

test('a longer header and more stages than this client knows are read, not refused', () => {
  const header = example('rendered-header-example');
  // Two stages more than this client knows, and 8 bytes after them.
  const count = STAGES.length + 2;
  const headerLength = 40 + 4 * count + 8;
  const message = new Uint8Array(headerLength + 4);
  message.set(header.subarray(0, 40));
  const view = new DataView(message.buffer);
  view.setUint16(6, headerLength, true);
  message[25] = count;
  view.setUint32(36, 4, true);
  for (let i = 0; i < count; i += 1) view.setUint32(40 + 4 * i, i + 1, true);
  message.set([0xff, 0xd8, 0xff, 0xd9], headerLength);
  const frame = decodeRenderedFrame(message);
  assert.equal(frame.timings.length, count);
  assert.equal(Object.keys(frame.stages).length, STAGES.length);
  assert.equal(frame.stages.reference_pixels, 8);
  assert.equal(frame.payload.length, 4);
});

test('every recorded server message parses, and every error code is known and in words', () => {
  const recording = JSON.parse(readFileSync(here('fixtures/server-messages.json'), 'utf8'));
  const codes = new Set();
  let frames = 0;
  for (const entry of recording.messages) {
    if (entry.binary_base64) {
      const frame = decodeRenderedFrame(Buffer.from(entry.binary_base64, 'base64'));
      assert.ok(frame.width > 0 && frame.height > 0, entry.name);
      if (frame.format === PixelFormat.RGBA8) assert.equal(frame.payload.length, frame.width * frame.height * 4);
      else assert.ok(isJpeg(frame.payload), `${entry.name}: a JPEG payload`);
      frames += 1;
      continue;
    }
    const message = parseServerMessage(entry.text);
    assert.ok(message.known, `${entry.name}: ${message.type} is a type this client knows`);
    if (message.type === 'error') {
      assert.equal(message.code, entry.code, entry.name);
      assert.ok(ERROR_CODES[message.code], `${message.code} has words`);
      assert.ok(describeError(message).startsWith(ERROR_CODES[message.code]));
      codes.add(message.code);
    }
    if (entry.close) {
      assert.ok(CLOSE_CODES[entry.close.code], `close ${entry.close.code} (${entry.name}) has words`);
      assert.notEqual(describeClose(entry.close.code, entry.close.reason).then, undefined);
    }
  }
  assert.deepEqual([...codes].sort(), Object.keys(ERROR_CODES).sort(), 'the recording has every code this client knows, and no other');
  assert.ok(frames >= 1, 'the recording has rendered frames');
});

test('fatal handshake errors stop the client; going away, full and lost connections retry; removal waits', () => {
  assert.equal(describeClose(4401).then, 'stop');
  assert.equal(describeClose(4404).then, 'stop');
  assert.equal(describeClose(4400).then, 'stop');
  assert.equal(describeClose(1000).then, 'stop');
  assert.equal(describeClose(1001).then, 'retry');
  assert.equal(describeClose(1006).then, 'retry');
  assert.equal(describeClose(4429).then, 'retry');
  assert.equal(describeClose(4403).then, 'wait');
  assert.equal(describeClose(4999).then, 'retry');
  // What this client itself broke would break again: no retry.
  for (const code of [1002, 1007, 1009]) assert.equal(describeClose(code).then, 'stop', String(code));
  assert.match(describeClose(4999).words, /4999/);
});

test('a hello and control messages are checked as the server checks them', () => {
  const h = hello({ session: 'demo', userName: 'Ann', keyColor: '#00FF40', output: output('jpeg', 70) });
  assert.deepEqual(h, { type: 'hello', protocol_version: 2, session: 'demo', user_name: 'Ann', key_color: '#00ff40', output: { format: 'jpeg', quality: 70 } });
  assert.throws(() => hello({ session: '', userName: 'A', keyColor: '#00ff40' }), (e) => e.code === 'bad_handshake');
  assert.throws(() => hello({ session: 'x'.repeat(65), userName: 'A', keyColor: '#00ff40' }), (e) => e.code === 'bad_handshake');
  assert.throws(() => hello({ session: 'demo', userName: 'A\n', keyColor: '#00ff40' }), (e) => e.code === 'bad_handshake');
  assert.throws(() => hello({ session: 'demo', userName: 'A', keyColor: 'green' }), (e) => e.code === 'bad_handshake');
  assert.throws(() => output('jpeg', 0), (e) => e.code === 'bad_message');
  assert.throws(() => output('png'), (e) => e.code === 'bad_message');
  assert.throws(() => messages.pose({ ...examplePose, orientation: [0, 0, 0, 0] }, 1), (e) => e.code === 'bad_pose');
  assert.deepEqual(messages.calibrateKey(), { type: 'calibrate_key' });
  assert.equal(PALETTE.length, 6);
  assert.throws(() => parseServerMessage('[1]'), (e) => e.code === 'bad_message');
  assert.throws(() => parseServerMessage('{"type":"error"}'), (e) => e.code === 'bad_message');
  assert.equal(parseServerMessage('{"type":"news","x":1}').known, false);
  const table = { id: 'table', kind: 'table', pose: examplePose, points: [[1, 2], [3, 4], [5, 6]], plane: { point: [0, 0.75, 0], normal: [0, 1, 0] } };
  assert.equal(messages.traceSurface(table).type, 'trace_surface');
  assert.equal(messages.traceSurface({ ...table, plane: { marker: 3 } }).plane.marker, 3);
  assert.throws(() => messages.traceSurface({ ...table, plane: { marker: 3, point: [0, 0, 0] } }), (e) => e.code === 'bad_message');
  assert.throws(() => messages.traceSurface({ ...table, points: [[1, NaN]] }), (e) => e.code === 'bad_message');
  assert.notEqual(parseServerMessage('{"type":"surface","surface":{}}').known, false);
});

// --- the client against a scripted socket ---

class ScriptedSocket {
  static made = [];

  constructor(url) {
    this.url = url;
    this.sent = [];
    this.readyState = 0;
    ScriptedSocket.made.push(this);
  }

  send(data) {
    this.sent.push(data);
  }

  close(code) {
    this.readyState = 3;
    this.closedWith = code;
  }

  open() {
    this.readyState = 1;
    this.onopen?.();
  }

  text(value) {
    this.onmessage?.({ data: JSON.stringify(value) });
  }

  binary(bytes) {
    this.onmessage?.({ data: bytes.buffer.slice(bytes.byteOffset, bytes.byteOffset + bytes.byteLength) });
  }

  end(code, reason = '') {
    this.readyState = 3;
    this.onclose?.({ code, reason });
  }
}

function scriptedClient() {
  ScriptedSocket.made = [];
  const timers = { pending: [], setTimeout(f, ms) { this.pending.push({ f, ms }); return this.pending.length; }, clearTimeout() {} };
  let now = 1000;
  const client = new MrdomeClient({
    url: 'ws://dome/ws',
    hello: { session: 'demo', userName: 'Ann', keyColor: '#00c83c' },
    WebSocket: ScriptedSocket,
    clock: () => now,
    epochMs: 0,
    random: () => 0.5,
    timers,
  });
  return { client, timers, advance: (ms) => { now += ms; }, socket: () => ScriptedSocket.made.at(-1) };
}

const welcome = { type: 'welcome', protocol_version: 2, user_id: 7, session: 'demo', limits: { max_fps: 60 }, output: { format: 'jpeg', quality: 85 }, role: 'visitor' };

function rendered(sequence, captureTimeUs) {
  const m = new Uint8Array(40 + 24 + 4);
  const v = new DataView(m.buffer);
  m.set([0x4d, 0x52, 0x44, 0x52]);
  v.setUint16(4, 1, true);
  v.setUint16(6, 64, true);
  v.setBigUint64(8, BigInt(sequence), true);
  v.setBigUint64(16, BigInt(captureTimeUs), true);
  m[24] = 1;
  m[25] = 6;
  v.setUint32(28, 2, true);
  v.setUint32(32, 2, true);
  v.setUint32(36, 4, true);
  m.set([0xff, 0xd8, 0xff, 0xd9], 64);
  return m;
}

test('the client says hello on open, sends one frame at a time, and times the answers', () => {
  const { client, advance, socket } = scriptedClient();
  const states = [];
  client.addEventListener('state', (e) => states.push(e.state));
  client.connect();
  socket().open();
  assert.equal(JSON.parse(socket().sent[0]).type, 'hello');
  assert.equal(client.sendFrame({ pose: examplePose, width: 2, height: 2, payload: jpegOf(8) }), null, 'nothing before the welcome');
  socket().text(welcome);
  assert.equal(client.state, 'joined');
  const first = client.sendFrame({ pose: examplePose, width: 2, height: 2, payload: jpegOf(8) });
  assert.equal(first, 1);
  assert.equal(client.sendFrame({ pose: examplePose, width: 2, height: 2, payload: jpegOf(8) }), null, 'one in flight');
  const sent = decodeCameraHeader(socket().sent[1]);
  advance(40);
  socket().binary(rendered(1, sent.captureTimeUs));
  assert.equal(client.stats.received, 1);
  assert.ok(Math.abs(client.stats.latencyMs - 40) < 1e-6, `latency ${client.stats.latencyMs}`);
  assert.equal(client.sendFrame({ pose: examplePose, width: 2, height: 2, payload: jpegOf(8) }), 2, 'answered: the next may go');
  advance(2500);
  assert.ok(client.canSendFrame(), 'a frame the server dropped without reply is given up on');
  assert.equal(client.stats.unanswered, 1);
  assert.deepEqual(states, ['connecting', 'joined']);
  // The server begins to close (a restart): nothing more is sent, though the close event has
  // not come yet.
  socket().readyState = 2;
  const before = socket().sent.length;
  assert.ok(!client.canSendFrame());
  assert.equal(client.sendFrame({ pose: examplePose, width: 2, height: 2, payload: jpegOf(8) }), null);
  assert.equal(client.send({ type: 'set_key' }), false);
  assert.equal(socket().sent.length, before);
});

test('an error about the frame in flight frees the slot, and a broken server frame is reported, not thrown', () => {
  const { client, socket } = scriptedClient();
  const errors = [];
  client.addEventListener('servererror', (e) => errors.push(e.error.code));
  client.connect();
  socket().open();
  socket().text(welcome);
  client.sendFrame({ pose: examplePose, width: 2, height: 2, payload: jpegOf(8) });
  // A failed calibration names the frame, which is still rendered: it stays in flight.
  socket().text({ type: 'error', code: 'bad_message', message: 'no cloth', fatal: false, sequence: 1 });
  assert.ok(!client.canSendFrame());
  socket().text({ type: 'error', code: 'undecodable_image', message: 'no', fatal: false, sequence: 1 });
  assert.ok(client.canSendFrame());
  assert.equal(client.stats.refused, 1);
  socket().binary(new Uint8Array([1, 2, 3]));
  socket().onmessage({ data: 'not json' });
  assert.deepEqual(errors, ['bad_message', 'undecodable_image', 'bad_header', 'bad_message']);
  assert.equal(client.state, 'joined');
});

test('a lost connection is retried with growing backoff, reset by a welcome', () => {
  const { client, timers, socket } = scriptedClient();
  client.connect();
  socket().end(1006);
  assert.equal(client.state, 'waiting');
  assert.equal(timers.pending.at(-1).ms, backoffMs(0, () => 0.5));
  timers.pending.at(-1).f();
  socket().end(1006);
  assert.equal(timers.pending.at(-1).ms, backoffMs(1, () => 0.5));
  assert.ok(timers.pending.at(-1).ms > timers.pending.at(-2).ms);
  timers.pending.at(-1).f();
  socket().open();
  socket().text(welcome);
  assert.equal(client.attempt, 0);
  socket().text({ type: 'error', code: 'shutting_down', message: 'bye', fatal: true });
  socket().end(1001, 'server shutting down');
  assert.equal(client.state, 'waiting');
  assert.equal(timers.pending.at(-1).ms, backoffMs(0, () => 0.5));
  assert.equal(ScriptedSocket.made.length, 3);
  for (let attempt = 0; attempt < 30; attempt += 1) assert.ok(backoffMs(attempt) <= BACKOFF.maxMs);
});

test('a refused token stops the client with the words of the error; removal waits before rejoining', () => {
  const first = scriptedClient();
  first.client.connect();
  first.socket().open();
  first.socket().text({ type: 'error', code: 'unauthorized', message: 'join token does not match this session', fatal: true });
  let words = null;
  first.client.addEventListener('state', (e) => { words = e.words; });
  first.socket().end(4401);
  assert.equal(first.client.state, 'stopped');
  assert.match(words, /token is missing or wrong/);
  assert.equal(first.timers.pending.length, 0);

  const second = scriptedClient();
  second.client.connect();
  second.socket().open();
  second.socket().text(welcome);
  second.socket().text({ type: 'error', code: 'removed', message: 'removed by the operator', fatal: true });
  second.socket().end(4403);
  assert.equal(second.client.state, 'waiting');
  assert.equal(second.timers.pending.at(-1).ms, BACKOFF.removedMs);
});

test('close() says bye when joined and never reconnects', () => {
  const { client, timers, socket } = scriptedClient();
  client.connect();
  socket().open();
  socket().text(welcome);
  const s = socket();
  client.close();
  assert.equal(JSON.parse(s.sent.at(-1)).type, 'bye');
  assert.equal(s.onclose, null, 'the socket is let go: its close is not ours any more');
  assert.equal(client.state, 'stopped');
  assert.equal(timers.pending.length, 0);
  assert.equal(ScriptedSocket.made.length, 1);
});

test('a listener that closes the client on a close or a welcome ends it there', () => {
  const { client, timers, socket } = scriptedClient();
  client.addEventListener('closed', () => client.close());
  client.connect();
  socket().end(1006);
  assert.equal(client.state, 'stopped');
  const second = scriptedClient();
  const seen = [];
  second.client.addEventListener('state', (e) => {
    seen.push(e.state);
    if (e.state === 'joined') second.client.close();
  });
  second.client.addEventListener('message', () => seen.push('message'));
  second.client.connect();
  second.socket().open();
  second.socket().text(welcome);
  assert.deepEqual(seen, ['connecting', 'joined', 'stopped'], 'no message event after the stop');
  assert.equal(second.timers.pending.length, 0);
  void timers;
});

test('frames over the welcome\'s limits are refused before they are sent', () => {
  const { client, socket } = scriptedClient();
  client.connect();
  socket().open();
  socket().text({ ...welcome, limits: { max_width: 64, max_height: 64, max_frame_pixels: 1024, max_frame_bytes: 100, max_fps: 60 } });
  const frame = { pose: examplePose, width: 2, height: 2, payload: jpegOf(8) };
  assert.throws(() => client.sendFrame({ ...frame, width: 65 }), (e) => e.code === 'bad_dimensions');
  assert.throws(() => client.sendFrame({ ...frame, width: 64, height: 17 }), (e) => e.code === 'frame_too_large');
  assert.throws(() => client.sendFrame({ ...frame, payload: jpegOf(101) }), (e) => e.code === 'frame_too_large');
  assert.equal(socket().sent.length, 1, 'only the hello went');
  assert.equal(client.sendFrame(frame), 1);
});

// --- poses, against the DeviceOrientation specification's matrix in f64 ---

const DEG = Math.PI / 180;

/** The specification's rotation matrix of (alpha, beta, gamma), device to Earth (x east, y north, z up). */
function specMatrix(alpha, beta, gamma) {
  const [cA, sA, cB, sB, cG, sG] = [Math.cos(alpha * DEG), Math.sin(alpha * DEG), Math.cos(beta * DEG), Math.sin(beta * DEG), Math.cos(gamma * DEG), Math.sin(gamma * DEG)];
  return [
    [cA * cG - sA * sB * sG, -cB * sA, cG * sA * sB + cA * sG],
    [cG * sA + cA * sB * sG, cA * cB, sA * sG - cA * cG * sB],
    [-cB * sG, sB, cB * cG],
  ];
}

const apply = (m, v) => m.map((row) => row[0] * v[0] + row[1] * v[1] + row[2] * v[2]);
/** Earth (east, north, up) to the world (+x east, +y up, -z north), then the heading about +y. */
function toWorld(v, heading) {
  const [e, n, u] = v;
  const [x, y, z] = [e, u, -n];
  const c = Math.cos(heading * DEG);
  const s = Math.sin(heading * DEG);
  return [c * x + s * z, y, -s * x + c * z];
}

test('device orientation gives the pose the specification\'s matrix gives, within 1e-12', () => {
  const cases = [[0, 90, 0, 0, 0], [30, 90, 0, 0, 0], [0, 60, 0, 0, 0], [12, 75, -20, 0, 45], [200, 10, 80, 90, -30], [359, 170, -89, 270, 180], [45, 45, 45, 0, 10]];
  for (const [alpha, beta, gamma, screenAngle, heading] of cases) {
    const q = fromDeviceOrientation({ alpha, beta, gamma }, screenAngle, heading);
    const m = specMatrix(alpha, beta, gamma);
    const c = Math.cos(-screenAngle * DEG);
    const s = Math.sin(-screenAngle * DEG);
    for (const axis of [[1, 0, 0], [0, 1, 0], [0, 0, 1]]) {
      const device = [c * axis[0] - s * axis[1], s * axis[0] + c * axis[1], axis[2]];
      const expected = toWorld(apply(m, device), heading);
      const got = rotate(q, axis);
      for (let i = 0; i < 3; i += 1) assert.ok(Math.abs(got[i] - expected[i]) < 1e-12, `${[alpha, beta, gamma, screenAngle, heading]} axis ${axis}: ${got} vs ${expected}`);
    }
  }
});

test('an upright window looks ahead; turned left it looks west; flat it looks down', () => {
  const close = (a, b) => a.every((v, i) => Math.abs(v - b[i]) < 1e-12);
  assert.ok(close(fromDeviceOrientation({ alpha: 0, beta: 90, gamma: 0 }).map((v) => Math.abs(v)), [0, 0, 0, 1]));
  assert.ok(close(rotate(fromDeviceOrientation({ alpha: 90, beta: 90, gamma: 0 }), [0, 0, -1]), [-1, 0, 0]));
  assert.ok(close(rotate(fromDeviceOrientation({ alpha: 0, beta: 0, gamma: 0 }), [0, 0, -1]), [0, -1, 0]));
  assert.ok(close(rotate(fromDeviceOrientation({ alpha: 0, beta: 90, gamma: 0 }, 0, 90), [0, 0, -1]), [-1, 0, 0]), 'a heading of 90 faces west too');
  // Content at screen angle 90 (as a phone turned a quarter counter-clockwise shows it): the
  // image's right is the device's -y and its up the device's +x. The device upright, those
  // are world down and world right.
  const landscape = fromDeviceOrientation({ alpha: 0, beta: 90, gamma: 0 }, 90);
  assert.ok(close(rotate(landscape, [0, 0, -1]), [0, 0, -1]), 'still looking ahead');
  assert.ok(close(rotate(landscape, [1, 0, 0]), [0, -1, 0]), `image right: ${rotate(landscape, [1, 0, 0])}`);
  assert.ok(close(rotate(landscape, [0, 1, 0]), [1, 0, 0]), `image up: ${rotate(landscape, [0, 1, 0])}`);
});

test('intrinsics, fields of view, stations and viewer poses', () => {
  const k = intrinsics(640, 480, 60);
  assert.ok(Math.abs(k.fy - 240 / Math.tan(30 * DEG)) < 1e-12);
  assert.deepEqual([k.cx, k.cy], [320, 240]);
  assert.throws(() => intrinsics(640, 480, 0));
  assert.ok(Math.abs(verticalFov(90, 400, 400) - 90) < 1e-12);
  const place = station(new URLSearchParams('station=1,1.5,-2&heading=90'));
  assert.deepEqual(place, { position: [1, 1.5, -2], headingDegrees: 90 });
  assert.throws(() => station(new URLSearchParams('station=1,2')), /station/);
  const viewer = fromViewerPose({ position: { x: 0, y: 0, z: -1 }, orientation: { x: 0, y: 0, z: 0, w: 1 } }, place);
  assert.ok(Math.abs(viewer.position[0] - 0) < 1e-12 && Math.abs(viewer.position[2] + 2) < 1e-12, `a step ahead, turned west: ${viewer.position}`);
});

test('the ambiguity warning starts after five frames over 0.5 %, ends after five under 0.25 %, and ignores frames not measured', () => {
  const watch = new AmbiguityWatch();
  const feed = (ppm, n) => Array.from({ length: n }, () => watch.observe(ppm));
  // A visitor whose jacket matches their light: four frames are not yet enough.
  assert.deepEqual(feed(20000, 4), [false, false, false, false]);
  assert.equal(watch.warning, false);
  // A noisy frame under the threshold starts the count again.
  assert.equal(watch.observe(1000), false);
  assert.deepEqual(feed(20000, 5), [false, false, false, false, true]);
  assert.equal(watch.warning, true);
  assert.equal(watch.fraction, 0.02);
  // Not measured (the model has not seen the cloth): nothing changes, the last figure stays.
  assert.equal(watch.observe(AMBIGUITY_NOT_MEASURED), false);
  assert.equal(watch.observe(undefined), false);
  assert.equal(watch.fraction, 0.02);
  // Between the thresholds the warning holds; under 0.25 % for five frames it ends.
  assert.deepEqual(feed(4000, 10).filter(Boolean), []);
  assert.equal(watch.warning, true);
  assert.deepEqual(feed(100, 5), [false, false, false, false, true]);
  assert.equal(watch.warning, false);
  assert.equal(watch.fraction, 0.0001);
});
