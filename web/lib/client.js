// One user's connection to an mrdome server, with no DOM: the hello, one camera frame in flight
// at a time, rendered frames checked and timed, and reconnection with backoff where a close
// says it can help. The WebSocket constructor, the clock and the timers are given, so that Node
// tests drive it with no network.

import {
  PixelFormat, ProtocolError, decodeRenderedFrame, describeClose, describeError, encodeCameraFrame,
  hello as helloMessage, messages, parseServerMessage,
} from './protocol.js';

/** How long a frame may go unanswered before the next is sent: the server drops frames silently. */
export const IN_FLIGHT_TIMEOUT_MS = 2000;

/** Reconnection: the first wait, the longest, and the wait after the operator removed us. */
export const BACKOFF = Object.freeze({ firstMs: 500, maxMs: 15000, removedMs: 30000 });

/** The wait before reconnection attempt `attempt` (0 first), with jitter from `random()`. */
export function backoffMs(attempt, random = Math.random, backoff = BACKOFF) {
  const ceiling = Math.min(backoff.maxMs, backoff.firstMs * 2 ** Math.min(attempt, 20));
  return Math.round(ceiling * (0.5 + random() / 2));
}

const WINDOW_MS = 2000;

/** The codes with which the server refuses (and drops) a camera frame. */
const FRAME_REFUSALS = new Set(['bad_header', 'unsupported_version', 'bad_dimensions', 'frame_too_large', 'payload_mismatch', 'bad_pose', 'undecodable_image', 'forbidden']);

export class MrdomeClient extends EventTarget {
  /**
   * `url`: the server's `/ws`. `hello`: the hello's fields (see `protocol.hello`), or a
   * function returning them, read at each connection.
   */
  constructor({
    url, hello, WebSocket: Socket = globalThis.WebSocket, clock = () => globalThis.performance.now(),
    epochMs = globalThis.performance?.timeOrigin ?? 0, random = Math.random, timers = globalThis,
    backoff = BACKOFF, inFlightTimeoutMs = IN_FLIGHT_TIMEOUT_MS,
  }) {
    super();
    this.url = url;
    this.helloFields = hello;
    this.Socket = Socket;
    this.clock = clock;
    this.epochMs = epochMs;
    this.random = random;
    this.timers = timers;
    this.backoff = backoff;
    this.inFlightTimeoutMs = inFlightTimeoutMs;
    this.state = 'idle';
    /** Bumped by every connect and stop: a listener that did either ends what was under way. */
    this.generation = 0;
    this.socket = null;
    this.welcome = null;
    this.attempt = 0;
    this.retryTimer = null;
    this.sequence = 0;
    this.inFlight = null;
    this.lastError = null;
    this.lastClose = null;
    this.lastSent = null;
    this.received = [];
    this.stats = { sent: 0, received: 0, unanswered: 0, refused: 0, connections: 0, fps: 0, latencyMs: null, serverMs: null };
  }

  /** Microseconds on this client's clock (the epoch is the page's start, or Node's). */
  nowUs() {
    return Math.round((this.epochMs + this.clock()) * 1000);
  }

  setState(state, words) {
    this.state = state;
    this.dispatchEvent(Object.assign(new Event('state'), { state, words }));
  }

  /** Opens the connection (again) now. */
  connect() {
    this.cancelRetry();
    if (this.socket) this.detach();
    this.generation += 1;
    this.lastError = null;
    this.setState('connecting', 'connecting');
    let socket;
    try {
      socket = new this.Socket(this.url);
    } catch (err) {
      this.closed(1006, `cannot open ${this.url}: ${err.message}`);
      return;
    }
    socket.binaryType = 'arraybuffer';
    this.socket = socket;
    socket.onopen = () => {
      try {
        const fields = typeof this.helloFields === 'function' ? this.helloFields() : this.helloFields;
        socket.send(JSON.stringify(helloMessage(fields)));
      } catch (err) {
        this.lastError = { code: err.code ?? 'bad_handshake', message: err.message, fatal: true };
        this.dispatchEvent(Object.assign(new Event('servererror'), { error: this.lastError, words: err.message }));
        socket.close(1000);
        this.stop(err.message);
      }
    };
    socket.onmessage = (event) => this.receive(event.data);
    socket.onclose = (event) => {
      if (socket === this.socket) this.closed(event.code, event.reason);
    };
    socket.onerror = () => {};
  }

  /** Leaves the session: a bye where joined, and no reconnection. */
  close() {
    const socket = this.socket;
    if (this.writable()) socket.send(JSON.stringify(messages.bye()));
    else if (socket) socket.close(1000);
    this.stop('left');
  }

  stop(words) {
    this.cancelRetry();
    this.detach();
    this.generation += 1;
    this.setState('stopped', words);
  }

  detach() {
    const socket = this.socket;
    this.socket = null;
    this.welcome = null;
    this.inFlight = null;
    if (socket) {
      socket.onopen = socket.onmessage = socket.onerror = null;
      socket.onclose = null;
      if (socket.readyState === 0 || socket.readyState === 1) socket.close(1000);
    }
  }

  cancelRetry() {
    if (this.retryTimer !== null) this.timers.clearTimeout(this.retryTimer);
    this.retryTimer = null;
  }

  closed(code, reason) {
    this.socket = null;
    this.welcome = null;
    this.inFlight = null;
    const close = describeClose(code, reason);
    this.lastClose = close;
    // A fatal error just before the close says more than the close code.
    const words = this.lastError?.fatal ? describeError(this.lastError) : close.words;
    let retryInMs = null;
    if (close.then === 'retry') retryInMs = backoffMs(this.attempt, this.random, this.backoff);
    else if (close.then === 'wait') retryInMs = this.backoff.removedMs;
    // Decide and schedule first, then tell the listeners, who may close or reconnect.
    if (retryInMs !== null) {
      this.attempt += 1;
      this.retryTimer = this.timers.setTimeout(() => {
        this.retryTimer = null;
        this.connect();
      }, retryInMs);
    }
    const generation = this.generation;
    this.dispatchEvent(Object.assign(new Event('closed'), { ...close, words, retryInMs }));
    if (generation !== this.generation) return;
    if (retryInMs === null) this.setState('stopped', words);
    else this.setState('waiting', `${words}; reconnecting in ${(retryInMs / 1000).toFixed(1)} s`);
  }

  receive(data) {
    if (typeof data === 'string') {
      let message;
      try {
        message = parseServerMessage(data);
      } catch (err) {
        this.protocolBreach(err);
        return;
      }
      this.text(message);
      return;
    }
    let frame;
    try {
      frame = decodeRenderedFrame(data);
    } catch (err) {
      this.protocolBreach(err);
      return;
    }
    const now = this.clock();
    if (this.inFlight && frame.sequence >= this.inFlight.sequence) this.inFlight = null;
    const latencyMs = (now + this.epochMs) - Number(frame.captureTimeUs) / 1000;
    this.received.push(now);
    while (this.received.length && this.received[0] < now - WINDOW_MS) this.received.shift();
    const stats = this.stats;
    stats.received += 1;
    stats.fps = this.received.length / (WINDOW_MS / 1000);
    stats.latencyMs = stats.latencyMs === null ? latencyMs : 0.8 * stats.latencyMs + 0.2 * latencyMs;
    stats.serverMs = frame.timings.slice(0, 6).reduce((a, b) => a + b, 0) / 1000;
    this.dispatchEvent(Object.assign(new Event('frame'), { frame, latencyMs }));
  }

  text(message) {
    const generation = this.generation;
    if (message.type === 'welcome') {
      this.welcome = message;
      this.attempt = 0;
      this.lastError = null;
      this.stats.connections += 1;
      this.setState('joined', `joined ${message.session} as ${message.role ?? 'visitor'} (user ${message.user_id})`);
    } else if (message.type === 'error') {
      this.lastError = message;
      // Only a refused frame is dropped; other errors may name the frame they came with (a
      // failed calibrate_key), which is rendered as usual.
      if (FRAME_REFUSALS.has(message.code) && this.inFlight && Number.isInteger(message.sequence)
          && BigInt(message.sequence) === this.inFlight.sequence) {
        this.inFlight = null;
        this.stats.refused += 1;
      }
      this.dispatchEvent(Object.assign(new Event('servererror'), { error: message, words: describeError(message) }));
    }
    if (generation !== this.generation) return;
    this.dispatchEvent(Object.assign(new Event('message'), { message }));
  }

  /** A server message this client cannot read: a server bug, reported and skipped. */
  protocolBreach(err) {
    const error = { code: err instanceof ProtocolError ? err.code : 'bad_message', message: `from the server: ${err.message}`, fatal: false };
    this.dispatchEvent(Object.assign(new Event('servererror'), { error, words: describeError(error) }));
  }

  /**
   * Whether messages may go: joined, on a socket still open. One the server has begun to close
   * (a restart's 1001) is not, though its close event has not come yet: a send on it is lost,
   * and the browser warns.
   */
  writable() {
    return this.state === 'joined' && this.socket?.readyState === 1;
  }

  /** Sends a control message (see `protocol.messages`); false when not joined. */
  send(message) {
    if (!this.writable()) return false;
    this.socket.send(JSON.stringify(message));
    return true;
  }

  /** Whether a camera frame may go now: joined, and the last one answered or given up on. */
  canSendFrame() {
    if (!this.writable()) return false;
    if (this.inFlight && this.clock() - this.inFlight.sentAt > this.inFlightTimeoutMs) {
      this.inFlight = null;
      this.stats.unanswered += 1;
    }
    return this.inFlight === null;
  }

  /**
   * Sends one camera frame (`pose`, `format`, `width`, `height`, `payload`, and the
   * `captureTimeUs` its image was taken at, by `nowUs()`; now by default), numbered here.
   * Returns its sequence, or null when one is still in flight or not joined; throws a
   * `ProtocolError` for a frame the welcome's limits refuse.
   */
  sendFrame({ pose, format = PixelFormat.JPEG, width, height, payload, captureTimeUs = this.nowUs() }) {
    if (!this.canSendFrame()) return null;
    checkLimits(this.welcome.limits, width, height, payload.length);
    this.sequence += 1;
    const message = encodeCameraFrame({ sequence: this.sequence, captureTimeUs, pose, format, width, height, payload });
    this.socket.send(message);
    this.lastSent = message;
    this.inFlight = { sequence: BigInt(this.sequence), sentAt: this.clock() };
    this.stats.sent += 1;
    return this.sequence;
  }
}

/** Refuses, as the server would, a frame over the welcome's limits (absent limits: none). */
function checkLimits(limits, width, height, bytes) {
  if (!limits) return;
  if ((limits.max_width && width > limits.max_width) || (limits.max_height && height > limits.max_height)) {
    throw new ProtocolError('bad_dimensions', `${width}x${height} is over the server's ${limits.max_width}x${limits.max_height}`);
  }
  if (limits.max_frame_pixels && width * height > limits.max_frame_pixels) {
    throw new ProtocolError('frame_too_large', `${width * height} pixels is over the server's ${limits.max_frame_pixels}`);
  }
  if (limits.max_frame_bytes && bytes > limits.max_frame_bytes) {
    throw new ProtocolError('frame_too_large', `${bytes} bytes is over the server's ${limits.max_frame_bytes}`);
  }
}
