// The mrdome client protocol, version 2 (client-protocol/PROTOCOL.md), with no DOM: the binary
// headers, the JSON messages a client sends, the checks a client makes on what it receives, and
// every error and close code in words. Runs in browsers and in Node alike.

export const PROTOCOL_VERSION = 2;

export const CAMERA_MAGIC = 'MRDF';
export const CAMERA_HEADER_BYTES = 84;
export const RENDERED_MAGIC = 'MRDR';
export const RENDERED_HEADER_BYTES = 40;
export const HEADER_VERSION = 1;

/** Pixel formats of camera and rendered frames. */
export const PixelFormat = Object.freeze({ JPEG: 1, RGBA8: 2 });

/** The rendered header's stage timings, in order; later servers may append more. */
export const STAGES = Object.freeze([
  'queue', 'decode', 'upload', 'render', 'readback', 'encode', 'reference', 'reference_pixels',
  'stats_stride', 'ambiguous_ppm',
]);

/** Stage `ambiguous_ppm` when the key's model has not seen the cloth yet. */
export const AMBIGUITY_NOT_MEASURED = 0xffffffff;

/**
 * Whether a visitor should be told that part of what their camera sees matches their light's
 * colour (clothes near the key: the virtual world may show through them). Fed each frame's
 * `ambiguous_ppm`; the warning starts after `frames` frames in a row over `over` parts per
 * million and ends after as many under `under` (so one noisy frame neither starts nor ends
 * it); frames not measured change nothing. The default 0.5 % is above every frame without
 * near-key clothes in `mrdome bench key` (at most 0.38 %) and below those with them.
 */
export class AmbiguityWatch {
  constructor({ over = 5000, under = 2500, frames = 5 } = {}) {
    this.over = over;
    this.under = under;
    this.frames = frames;
    this.warning = false;
    this.fraction = null;
    this.run = 0;
  }

  /** Takes one frame's `ambiguous_ppm`; returns whether the warning started or ended. */
  observe(ppm) {
    if (ppm === undefined || ppm === AMBIGUITY_NOT_MEASURED) return false;
    this.fraction = ppm / 1e6;
    const against = this.warning ? ppm < this.under : ppm > this.over;
    this.run = against ? this.run + 1 : 0;
    if (this.run < this.frames) return false;
    this.warning = !this.warning;
    this.run = 0;
    return true;
  }
}

/** The colour transfer's reference (stage 6), by its number. */
export const REFERENCES = Object.freeze(['none', 'surfaces', 'room', 'fallback', 'render']);

/** The server's default palette of key colours (sRGB), in the order it suggests them. */
export const PALETTE = Object.freeze(['#00c83c', '#d200be', '#0050ff', '#ff7800', '#00c8dc', '#e6d200']);

/** Every error code, with what it means to a person. A code is never renamed. */
export const ERROR_CODES = Object.freeze({
  bad_message: 'the server could not use a message this client sent',
  unknown_message: 'the server does not know a message this client sent',
  handshake_required: 'the connection did not start with a hello',
  bad_handshake: 'the join request was invalid (name, session or key colour)',
  unsupported_version: 'the server does not speak this client\'s protocol version',
  unauthorized: 'the join token is missing or wrong for this session',
  unknown_session: 'there is no such dome session on this server',
  server_full: 'the server has no room for another user; trying again shortly',
  handshake_timeout: 'the join took too long',
  bad_header: 'a camera frame\'s header was malformed',
  frame_too_large: 'a camera frame was larger than the server accepts',
  bad_dimensions: 'a camera frame\'s size was out of bounds',
  payload_mismatch: 'a camera frame\'s image did not match its header',
  bad_pose: 'the camera pose was not valid',
  undecodable_image: 'the server could not decode a camera frame',
  rate_limited: 'messages came faster than the server takes them',
  internal: 'the server failed',
  shutting_down: 'the server is shutting down',
  forbidden: 'this user\'s role may not do that',
  removed: 'the session\'s operator removed this user',
  key_conflict: 'another user in this session has a key colour too close to this one',
});

/**
 * Close codes, each with its meaning and what a client should do next: `retry` (reconnect with
 * backoff), `wait` (reconnect, but not at once) or `stop` (reconnecting cannot help).
 */
export const CLOSE_CODES = Object.freeze({
  1000: { words: 'left the session', then: 'stop' },
  1001: { words: 'the server is going away', then: 'retry' },
  1002: { words: 'this client broke the WebSocket framing', then: 'stop' },
  1006: { words: 'the connection was lost', then: 'retry' },
  1007: { words: 'this client sent a text message that was not UTF-8', then: 'stop' },
  1009: { words: 'this client sent a message too big for the server', then: 'stop' },
  4400: { words: 'the join request was refused', then: 'stop' },
  4401: { words: 'the join token was refused', then: 'stop' },
  4403: { words: 'removed from the session by its operator', then: 'wait' },
  4404: { words: 'there is no such session', then: 'stop' },
  4406: { words: 'the server does not speak this protocol version', then: 'stop' },
  4408: { words: 'the join took too long', then: 'retry' },
  4410: { words: 'the server heard nothing from this client for too long', then: 'retry' },
  4412: { words: 'this client read its frames too slowly', then: 'retry' },
  4429: { words: 'the server is full', then: 'retry' },
  4500: { words: 'the server failed', then: 'retry' },
});

/** A message from the server that breaks the protocol, or a value this client may not send. */
export class ProtocolError extends Error {
  constructor(code, message) {
    super(message);
    this.name = 'ProtocolError';
    this.code = code;
  }
}

/** The words for an `error` message: its code's meaning, then the server's own message. */
export function describeError(error) {
  const meaning = ERROR_CODES[error.code] ?? `error ${error.code}`;
  return error.message ? `${meaning}: ${error.message}` : meaning;
}

/** The words for a close, and what to do next (see `CLOSE_CODES`). */
export function describeClose(code, reason = '') {
  const known = CLOSE_CODES[code];
  const words = known ? known.words : (code >= 4000 ? `closed by the server (${code})` : `closed (${code})`);
  const then = known ? known.then : 'retry';
  return { code, words: reason ? `${words} (${reason})` : words, then };
}

const KEY_COLOR = /^#[0-9a-fA-F]{6}$/;

/** Whether `s` is a key colour as the protocol writes one. */
export function isKeyColor(s) {
  return typeof s === 'string' && KEY_COLOR.test(s);
}

/** A key colour's sRGB bytes. */
export function keyColorBytes(s) {
  if (!isKeyColor(s)) throw new ProtocolError('bad_message', `not a key colour: ${JSON.stringify(s)}`);
  return [1, 3, 5].map((i) => parseInt(s.slice(i, i + 2), 16));
}

const NAME_CONTROL = /[\u0000-\u001f\u007f-\u009f]/;

function checkName(what, s, maxBytes) {
  if (typeof s !== 'string' || s.length === 0) throw new ProtocolError('bad_handshake', `${what} must not be empty`);
  const bytes = new TextEncoder().encode(s).length;
  if (bytes > maxBytes) throw new ProtocolError('bad_handshake', `${what} is ${bytes} bytes, at most ${maxBytes}`);
  if (NAME_CONTROL.test(s)) throw new ProtocolError('bad_handshake', `${what} has a control character`);
}

/** An output format: `{format: 'jpeg', quality}` (1..=100) or `{format: 'rgba8'}`. */
export function output(format = 'jpeg', quality = 85) {
  if (format === 'rgba8') return { format: 'rgba8' };
  if (format !== 'jpeg') throw new ProtocolError('bad_message', `no output format ${JSON.stringify(format)}`);
  if (!Number.isInteger(quality) || quality < 1 || quality > 100) {
    throw new ProtocolError('bad_message', `JPEG quality must be an integer 1 to 100, got ${quality}`);
  }
  return { format: 'jpeg', quality };
}

/** The hello, checked as the server will check it. */
export function hello({ session, userName, keyColor, token, output: out }) {
  checkName('session', session, 64);
  checkName('user name', userName, 64);
  if (!isKeyColor(keyColor)) throw new ProtocolError('bad_handshake', `not a key colour: ${JSON.stringify(keyColor)}`);
  const message = { type: 'hello', protocol_version: PROTOCOL_VERSION, session, user_name: userName, key_color: keyColor.toLowerCase() };
  if (token) {
    if (new TextEncoder().encode(token).length > 1024 || NAME_CONTROL.test(token)) {
      throw new ProtocolError('bad_handshake', 'the token is over 1024 bytes or has a control character');
    }
    message.token = token;
  }
  if (out) message.output = out;
  return message;
}

const finite = (v) => typeof v === 'number' && Number.isFinite(v);

/** Why `pose` is not valid as the server judges poses, or null when it is. */
export function poseProblem(pose) {
  const { position, orientation, intrinsics } = pose ?? {};
  if (!Array.isArray(position) || position.length !== 3 || !position.every((c) => finite(c) && Math.abs(c) <= 100000)) {
    return 'position must be three finite numbers within 100 km';
  }
  if (!Array.isArray(orientation) || orientation.length !== 4 || !orientation.every(finite)) {
    return 'orientation must be four finite numbers';
  }
  const norm = Math.hypot(...orientation);
  if (Math.abs(norm - 1) > 0.001) return `orientation must be a unit quaternion, its norm is ${norm}`;
  const { fx, fy, cx, cy } = intrinsics ?? {};
  if (![fx, fy].every((f) => finite(f) && f > 0 && f <= 1e6)) return 'fx and fy must be finite, over 0 and at most 1e6';
  if (![cx, cy].every((c) => finite(c) && Math.abs(c) <= 1e7)) return 'cx and cy must be finite and within 1e7';
  return null;
}

function checkPose(pose) {
  const problem = poseProblem(pose);
  if (problem) throw new ProtocolError('bad_pose', problem);
}

/** The most points a traced outline may have (`trace_surface`). */
export const MAX_OUTLINE_POINTS = 4096;

/** Control messages, each checked before it is sent. */
export const messages = Object.freeze({
  pose(pose, captureTimeUs) {
    checkPose(pose);
    return { type: 'pose', pose, capture_time_us: Math.floor(captureTimeUs) };
  },
  setOutput(out) {
    return { type: 'set_output', output: out };
  },
  setKey(update) {
    if (update.key_color !== undefined && !isKeyColor(update.key_color)) {
      throw new ProtocolError('bad_message', `not a key colour: ${JSON.stringify(update.key_color)}`);
    }
    return { type: 'set_key', ...update };
  },
  calibrateKey() {
    return { type: 'calibrate_key' };
  },
  setLight(light) {
    return { type: 'set_light', light };
  },
  removeLight(id) {
    return { type: 'remove_light', id };
  },
  getLights() {
    return { type: 'get_lights' };
  },
  /**
   * A real surface traced on a camera frame (operator or capture role): `points` in that
   * frame's pixels, `plane` `{ marker }` or `{ point, normal }`; the server answers `surface`.
   */
  traceSurface({ id, kind, pose, points, plane }) {
    checkPose(pose);
    if (!Array.isArray(points) || points.length > MAX_OUTLINE_POINTS || !points.every((p) => Array.isArray(p) && p.length === 2 && p.every(finite))) {
      throw new ProtocolError('bad_message', `trace_surface: at most ${MAX_OUTLINE_POINTS} points of two finite numbers each`);
    }
    const explicit = plane && plane.marker === undefined && [plane.point, plane.normal].every((v) => Array.isArray(v) && v.length === 3 && v.every(finite));
    const marker = plane && Number.isInteger(plane.marker) && plane.point === undefined && plane.normal === undefined;
    if (!explicit && !marker) {
      throw new ProtocolError('bad_message', 'trace_surface: the plane is a marker id alone, or a point and a normal');
    }
    return { type: 'trace_surface', id, ...(kind ? { kind } : {}), pose, points, plane };
  },
  ping(nonce) {
    return { type: 'ping', nonce };
  },
  bye() {
    return { type: 'bye' };
  },
});

const SERVER_TYPES = new Set(['welcome', 'error', 'pong', 'output', 'color_transfer', 'key', 'environment', 'lights', 'picked', 'surface']);

/**
 * A server text message as an object. Unknown fields are kept (a client ignores them); an
 * unknown type is returned too, flagged `known: false`, so that a newer server's additions are
 * skipped rather than fatal.
 */
export function parseServerMessage(text) {
  let value;
  try {
    value = JSON.parse(text);
  } catch (err) {
    throw new ProtocolError('bad_message', `a server text message that is not JSON: ${err.message}`);
  }
  if (value === null || typeof value !== 'object' || Array.isArray(value) || typeof value.type !== 'string') {
    throw new ProtocolError('bad_message', 'a server text message that is not an object with a string type');
  }
  if (value.type === 'error' && (typeof value.code !== 'string' || typeof value.fatal !== 'boolean')) {
    throw new ProtocolError('bad_message', 'an error message without a string code and a boolean fatal');
  }
  if (value.type === 'welcome' && (!Number.isInteger(value.user_id) || typeof value.limits !== 'object')) {
    throw new ProtocolError('bad_message', 'a welcome without a user id and limits');
  }
  return Object.defineProperty(value, 'known', { value: SERVER_TYPES.has(value.type), enumerable: false });
}

function magicOf(bytes) {
  return String.fromCharCode(bytes[0], bytes[1], bytes[2], bytes[3]);
}

function asBytes(data) {
  if (data instanceof Uint8Array) return data;
  if (data instanceof ArrayBuffer) return new Uint8Array(data);
  if (ArrayBuffer.isView(data)) return new Uint8Array(data.buffer, data.byteOffset, data.byteLength);
  throw new ProtocolError('bad_header', 'a frame must be bytes');
}

/** Whether `bytes` start as a JPEG file does (SOI then a marker). */
export function isJpeg(bytes) {
  const b = asBytes(bytes);
  return b.length >= 4 && b[0] === 0xff && b[1] === 0xd8 && b[2] === 0xff;
}

/**
 * One camera-frame message: the 84-byte header and the payload. `format` is
 * `PixelFormat.JPEG` or `PixelFormat.RGBA8`; `captureTimeUs` a number or BigInt below 2^64.
 */
export function encodeCameraFrame({ sequence, captureTimeUs, pose, format, width, height, payload }) {
  checkPose(pose);
  const body = asBytes(payload);
  if (format !== PixelFormat.JPEG && format !== PixelFormat.RGBA8) throw new ProtocolError('bad_header', `no pixel format ${format}`);
  if (!Number.isInteger(width) || !Number.isInteger(height) || width <= 0 || height <= 0 || width > 0xffffffff || height > 0xffffffff) {
    throw new ProtocolError('bad_dimensions', `a frame must be at least 1x1, got ${width}x${height}`);
  }
  if (format === PixelFormat.RGBA8 && body.length !== width * height * 4) {
    throw new ProtocolError('payload_mismatch', `RGBA8 of ${width}x${height} needs ${width * height * 4} bytes, got ${body.length}`);
  }
  if (format === PixelFormat.JPEG && !isJpeg(body)) throw new ProtocolError('payload_mismatch', 'the payload is not a JPEG file');
  const message = new Uint8Array(CAMERA_HEADER_BYTES + body.length);
  const view = new DataView(message.buffer);
  for (let i = 0; i < 4; i += 1) message[i] = CAMERA_MAGIC.charCodeAt(i);
  view.setUint16(4, HEADER_VERSION, true);
  view.setUint16(6, CAMERA_HEADER_BYTES, true);
  view.setBigUint64(8, u64('sequence', sequence), true);
  view.setBigUint64(16, u64('capture time', captureTimeUs), true);
  pose.position.forEach((v, i) => view.setFloat32(24 + 4 * i, v, true));
  pose.orientation.forEach((v, i) => view.setFloat32(36 + 4 * i, v, true));
  const { fx, fy, cx, cy } = pose.intrinsics;
  [fx, fy, cx, cy].forEach((v, i) => view.setFloat32(52 + 4 * i, v, true));
  message[68] = format;
  view.setUint32(72, width, true);
  view.setUint32(76, height, true);
  view.setUint32(80, body.length, true);
  message.set(body, CAMERA_HEADER_BYTES);
  return message;
}

/** `value` (a number or a BigInt) as a u64, exactly. */
function u64(what, value) {
  const big = typeof value === 'bigint' ? value : (Number.isFinite(value) ? BigInt(Math.floor(value)) : -1n);
  if (big < 0n || big >= 2n ** 64n) throw new ProtocolError('bad_header', `${what} must be 0 to 2^64 - 1, got ${value}`);
  return big;
}

/** A camera-frame header read back (what the server reads), for tests and diagnostics. */
export function decodeCameraHeader(data) {
  const bytes = asBytes(data);
  if (bytes.length < CAMERA_HEADER_BYTES || magicOf(bytes) !== CAMERA_MAGIC) throw new ProtocolError('bad_header', 'not a camera frame');
  const view = new DataView(bytes.buffer, bytes.byteOffset, bytes.byteLength);
  const f = (o) => view.getFloat32(o, true);
  return {
    sequence: view.getBigUint64(8, true),
    captureTimeUs: view.getBigUint64(16, true),
    pose: {
      position: [f(24), f(28), f(32)],
      orientation: [f(36), f(40), f(44), f(48)],
      intrinsics: { fx: f(52), fy: f(56), cx: f(60), cy: f(64) },
    },
    format: bytes[68],
    width: view.getUint32(72, true),
    height: view.getUint32(76, true),
    payloadLength: view.getUint32(80, true),
  };
}

/**
 * A rendered frame, checked in the order PROTOCOL.md gives. Throws a `ProtocolError` with the
 * code of the first failed check. `payload` is a view into `data`, not a copy; `sequence` and
 * `captureTimeUs` are BigInts (u64), `stages` names the timings this client knows.
 */
export function decodeRenderedFrame(data) {
  const bytes = asBytes(data);
  if (bytes.length < 8 || magicOf(bytes) !== RENDERED_MAGIC) throw new ProtocolError('bad_header', 'not a rendered frame (magic MRDR)');
  const view = new DataView(bytes.buffer, bytes.byteOffset, bytes.byteLength);
  const version = view.getUint16(4, true);
  if (version !== HEADER_VERSION) throw new ProtocolError('unsupported_version', `rendered header version ${version}, this client reads 1`);
  const headerLength = view.getUint16(6, true);
  if (headerLength < RENDERED_HEADER_BYTES || bytes.length < headerLength) {
    throw new ProtocolError('bad_header', `header length ${headerLength} in a message of ${bytes.length} bytes`);
  }
  const format = bytes[24];
  const count = bytes[25];
  if (headerLength < RENDERED_HEADER_BYTES + 4 * count) {
    throw new ProtocolError('bad_header', `header length ${headerLength} cannot hold ${count} stage timings`);
  }
  if (format !== PixelFormat.JPEG && format !== PixelFormat.RGBA8) throw new ProtocolError('bad_header', `no pixel format ${format}`);
  const width = view.getUint32(28, true);
  const height = view.getUint32(32, true);
  if (width === 0 || height === 0) throw new ProtocolError('bad_dimensions', `a rendered frame of ${width}x${height}`);
  const payloadLength = view.getUint32(36, true);
  if (bytes.length !== headerLength + payloadLength) {
    throw new ProtocolError('payload_mismatch', `a message of ${bytes.length} bytes, header says ${headerLength} + ${payloadLength}`);
  }
  if (format === PixelFormat.RGBA8 && payloadLength !== width * height * 4) {
    throw new ProtocolError('payload_mismatch', `RGBA8 of ${width}x${height} needs ${width * height * 4} bytes, got ${payloadLength}`);
  }
  if (format === PixelFormat.JPEG && payloadLength < 4) throw new ProtocolError('payload_mismatch', 'a JPEG payload under 4 bytes');
  const timings = [];
  for (let i = 0; i < count; i += 1) timings.push(view.getUint32(RENDERED_HEADER_BYTES + 4 * i, true));
  const stages = {};
  timings.forEach((t, i) => {
    if (i < STAGES.length) stages[STAGES[i]] = t;
  });
  return {
    sequence: view.getBigUint64(8, true),
    captureTimeUs: view.getBigUint64(16, true),
    format,
    width,
    height,
    timings,
    stages,
    reference: stages.reference === undefined ? undefined : (REFERENCES[stages.reference] ?? `reference ${stages.reference}`),
    payload: bytes.subarray(headerLength, headerLength + payloadLength),
  };
}
