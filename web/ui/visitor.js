// The visitor page, `/`: an MR window. The camera streams to the server one frame at a time,
// tagged with the window's pose; the answers are drawn full screen. Its state is
// `window.mrdome`, for people debugging a kiosk and for the browser tests.
//
// URL parameters (all optional): session, token (a kiosk token), name, key (#rrggbb), fov
// (vertical, degrees), quality, station (x,y,z m), heading (degrees), fps (most frames a second).

import { MrdomeClient } from '../lib/client.js';
import { AmbiguityWatch, PALETTE, PixelFormat, decodeCameraHeader, isJpeg, messages, output } from '../lib/protocol.js';
import { fromDeviceOrientation, fromViewerPose, intrinsics, station } from '../lib/pose.js';
import { FramePainter, say, socketUrl } from './common.js';

const $ = (id) => document.getElementById(id);
const view = $('view');
const video = $('camera');
const statusLine = $('status');
const notice = $('notice');
const keyAnswer = $('key-answer');
const ambiguityLine = $('ambiguity');
const form = $('settings');

const params = new URLSearchParams(location.search);
const settings = {
  session: params.get('session') ?? 'demo',
  token: params.get('token') ?? undefined,
  name: params.get('name') ?? `Window ${Math.floor(Math.random() * 900 + 100)}`,
  key: (params.get('key') ?? PALETTE[0]).toLowerCase(),
  fov: Number(params.get('fov') ?? '60'),
  quality: Number(params.get('quality') ?? '80'),
  fps: Number(params.get('fps') ?? '30'),
  place: station(params),
};

const painter = new FramePainter(view);
const encoder = new OffscreenCanvas(1, 1);
const encoderContext = encoder.getContext('2d', { willReadFrequently: true });

const mrdome = {
  settings,
  client: null,
  encoding: 'jpeg',
  orientation: null,
  orientationSource: 'station',
  /** The sensors' alpha when the window faced the station's heading (set by Align). */
  alphaZero: 0,
  xrPose: null,
  sentPose: null,
  lastFrame: null,
  lastKey: null,
  /** Whether (and how much of) the camera's view the key finds close to the light's colour. */
  ambiguity: new AmbiguityWatch(),
  lastError: null,
  lastClose: null,
  /** Every close code, in order. */
  closes: [],
  decoder: painter.decoder,
  get state() {
    return mrdome.client?.state;
  },
  get stats() {
    return mrdome.client?.stats;
  },
  get drawn() {
    return painter.drawn;
  },
  /** The pose the next frame will carry, for a frame of `width` x `height`. */
  pose(width, height) {
    if (mrdome.xrPose) return { ...mrdome.xrPose, intrinsics: intrinsics(width, height, settings.fov) };
    // The sensors' compass zero is the device's own (arbitrary on many): aligned, the window's
    // heading when the operator's front was faced is the station's heading.
    const sensed = mrdome.orientation ?? { alpha: 0, beta: 90, gamma: 0 };
    const angles = { ...sensed, alpha: (sensed.alpha ?? 0) - mrdome.alphaZero };
    const angle = screen.orientation?.angle ?? 0;
    return {
      position: settings.place.position,
      orientation: fromDeviceOrientation(angles, angle, settings.place.headingDegrees),
      intrinsics: intrinsics(width, height, settings.fov),
    };
  },
  /** The last camera frame sent, as RGBA pixels. */
  cameraPixels() {
    return encoderContext.getImageData(0, 0, encoder.width, encoder.height);
  },
  /** The last rendered frame drawn, as RGBA pixels. */
  viewPixels() {
    return view.getContext('2d').getImageData(0, 0, view.width, view.height);
  },
};
window.mrdome = mrdome;

let noticeTimer = null;
function warn(text, forMs = 6000) {
  say(notice, text);
  clearTimeout(noticeTimer);
  if (forMs) noticeTimer = setTimeout(() => say(notice, ''), forMs);
}

// --- the connection ---

let keyTries = 0;
let keyTimer = null;

function connect() {
  clearTimeout(keyTimer);
  keyTries = 0;
  mrdome.client?.close();
  painter.restart();
  const client = new MrdomeClient({
    url: socketUrl(),
    hello: () => ({
      session: settings.session,
      userName: settings.name,
      keyColor: settings.key,
      token: settings.token,
      output: output('jpeg', settings.quality),
    }),
  });
  mrdome.client = client;
  client.addEventListener('state', (e) => {
    statusLine.textContent = e.words;
    statusLine.dataset.state = e.state;
    $('calibrate').disabled = e.state !== 'joined';
    if (e.state === 'joined') {
      keyTries = 0;
      say(notice, '');
    }
  });
  client.addEventListener('servererror', (e) => {
    mrdome.lastError = e.error;
    if (e.error.code === 'key_conflict' && e.error.fatal && keyTries < PALETTE.length - 1) {
      // The cloth colour is taken in this session: try the palette's next colour, once each.
      keyTries += 1;
      const next = PALETTE[(PALETTE.indexOf(settings.key) + 1) % PALETTE.length];
      warn(`key colour ${settings.key} is taken in this session; trying ${next}`);
      settings.key = next;
      keyTimer = setTimeout(() => client.connect(), 250 * keyTries);
      return;
    }
    if (calibrating && !e.error.fatal && (e.error.code === 'bad_message' || e.error.code === 'key_conflict')) {
      calibrating = false;
      say(keyAnswer, `calibration failed: ${e.words}`);
      keyAnswer.dataset.outcome = 'failed';
    }
    warn(e.words, e.error.fatal ? 0 : 6000);
  });
  client.addEventListener('closed', (e) => {
    mrdome.lastClose = e;
    mrdome.closes.push(e.code);
    if (e.retryInMs === null) warn(e.words, 0);
  });
  client.addEventListener('message', (e) => {
    if (e.message.type === 'key') {
      mrdome.lastKey = e.message.key;
      if (e.message.key.calibrated) settings.key = e.message.key.key_color;
      if (calibrating) {
        calibrating = false;
        const k = e.message.key;
        say(keyAnswer, `calibrated: key colour ${k.key_color}, similarity ${k.similarity.toFixed(3)}, softness ${k.softness.toFixed(3)}`);
        keyAnswer.dataset.outcome = 'calibrated';
      }
    }
  });
  client.addEventListener('frame', (e) => {
    mrdome.lastFrame = {
      sequence: Number(e.frame.sequence),
      width: e.frame.width,
      height: e.frame.height,
      stages: e.frame.stages,
      latencyMs: e.latencyMs,
    };
    if (mrdome.ambiguity.observe(e.frame.stages.ambiguous_ppm)) {
      const percent = (100 * mrdome.ambiguity.fraction).toFixed(1);
      say(ambiguityLine, mrdome.ambiguity.warning
        ? `${percent} % of what the camera sees is close to the colour of your light: clothes of that colour may let the virtual world show through them.`
        : '');
    }
    painter.paint(e.frame).catch((err) => warn(`a rendered frame did not decode: ${err.message}`));
    $('fps').textContent = client.stats.fps.toFixed(1);
    $('latency').textContent = client.stats.latencyMs.toFixed(0);
    pump();
  });
  client.connect();
}

// --- the camera, one frame in flight ---

let encoding = false;
let lastSentAt = 0;
let pumpTimer = null;

/** The size frames go out at: the camera's, within the welcome's render limit. */
function frameSize() {
  let w = video.videoWidth;
  let h = video.videoHeight;
  const most = mrdome.client?.welcome?.limits?.max_render_pixels ?? 1920 * 1080;
  if (w * h > most) {
    const s = Math.sqrt(most / (w * h));
    w = Math.floor(w * s);
    h = Math.floor(h * s);
  }
  return [w, h];
}

async function encodeFrame(client, w, h) {
  if (encoder.width !== w || encoder.height !== h) {
    encoder.width = w;
    encoder.height = h;
  }
  encoderContext.drawImage(video, 0, 0, w, h);
  // The frame carries the pose and the time its image was taken at, not those after encoding.
  const taken = { pose: mrdome.pose(w, h), captureTimeUs: client.nowUs() };
  if (mrdome.encoding === 'jpeg') {
    const blob = await encoder.convertToBlob({ type: 'image/jpeg', quality: settings.quality / 100 });
    const bytes = new Uint8Array(await blob.arrayBuffer());
    // Some browsers encode PNG when asked for a type they lack: send raw pixels instead.
    if (blob.type === 'image/jpeg' && isJpeg(bytes)) return { ...taken, format: PixelFormat.JPEG, payload: bytes };
    mrdome.encoding = 'rgba8';
    warn(`this browser encodes ${blob.type || 'nothing'} when asked for JPEG; sending raw pixels`);
  }
  const pixels = encoderContext.getImageData(0, 0, w, h);
  return { ...taken, format: PixelFormat.RGBA8, payload: new Uint8Array(pixels.data.buffer) };
}

async function pump() {
  const client = mrdome.client;
  if (encoding || !client || video.readyState < 2 || !client.canSendFrame()) return;
  const fps = Math.min(settings.fps, client.welcome?.limits?.max_fps ?? 60);
  const early = 1000 / fps - (performance.now() - lastSentAt);
  if (early > 0) {
    // Answered before the next frame is due: send it when it is.
    if (pumpTimer === null) pumpTimer = setTimeout(() => { pumpTimer = null; pump(); }, early);
    return;
  }
  encoding = true;
  lastSentAt = performance.now();
  try {
    const [w, h] = frameSize();
    const { pose, captureTimeUs, format, payload } = await encodeFrame(client, w, h);
    if (client.sendFrame({ pose, captureTimeUs, format, width: w, height: h, payload }) !== null) {
      mrdome.sentPose = decodeCameraHeader(client.lastSent).pose;
    }
  } catch (err) {
    warn(`a camera frame could not be sent: ${err.message}`);
  } finally {
    encoding = false;
  }
}

async function startCamera() {
  if (!navigator.mediaDevices?.getUserMedia) {
    warn('this browser gives pages no camera (it needs https, or localhost)', 0);
    return;
  }
  try {
    const stream = await navigator.mediaDevices.getUserMedia({
      audio: false,
      video: { facingMode: 'environment', width: { ideal: 1280 }, height: { ideal: 720 } },
    });
    video.srcObject = stream;
    await video.play();
  } catch (err) {
    const why = err.name === 'NotAllowedError' ? 'camera permission was refused' : `no camera: ${err.message}`;
    warn(why, 0);
  }
}

// --- the pose ---

window.addEventListener('deviceorientation', (e) => {
  if (e.alpha === null && e.beta === null && e.gamma === null) return;
  mrdome.orientation = { alpha: e.alpha, beta: e.beta, gamma: e.gamma };
  $('align').hidden = false;
  if (!mrdome.xrPose) mrdome.orientationSource = 'deviceorientation';
  sendPose();
});

let lastPoseAt = 0;
function sendPose() {
  const client = mrdome.client;
  const now = performance.now();
  if (!client || client.state !== 'joined' || now - lastPoseAt < 100 || video.videoWidth === 0) return;
  lastPoseAt = now;
  const [w, h] = frameSize();
  client.send(messages.pose(mrdome.pose(w, h), client.nowUs()));
}

// iOS asks for motion permission, and only from a tap.
if (typeof DeviceOrientationEvent !== 'undefined' && typeof DeviceOrientationEvent.requestPermission === 'function') {
  const button = $('motion');
  button.hidden = false;
  button.addEventListener('click', async () => {
    const answer = await DeviceOrientationEvent.requestPermission().catch((err) => err.message);
    if (answer === 'granted') button.hidden = true;
    else warn(`motion permission: ${answer}`);
  });
}

// Where the browser tracks the device itself (WebXR), its viewer pose wins.
if (navigator.xr?.isSessionSupported) {
  navigator.xr.isSessionSupported('immersive-ar').then((supported) => {
    if (!supported) return;
    const button = $('xr');
    button.hidden = false;
    button.addEventListener('click', async () => {
      try {
        const session = await navigator.xr.requestSession('immersive-ar', { requiredFeatures: ['local'] });
        const space = await session.requestReferenceSpace('local');
        const onFrame = (t, xrFrame) => {
          const viewer = xrFrame.getViewerPose(space);
          if (viewer) {
            mrdome.xrPose = fromViewerPose(viewer.transform, settings.place);
            mrdome.orientationSource = 'webxr';
          }
          session.requestAnimationFrame(onFrame);
        };
        session.requestAnimationFrame(onFrame);
        session.addEventListener('end', () => {
          mrdome.xrPose = null;
          mrdome.orientationSource = mrdome.orientation ? 'deviceorientation' : 'station';
        });
        button.hidden = true;
      } catch (err) {
        warn(`AR tracking: ${err.message}`);
      }
    });
  }, () => {});
}

// Facing the dome's front (the station's heading), a tap makes that the window's heading.
$('align').addEventListener('click', () => {
  mrdome.alphaZero = mrdome.orientation?.alpha ?? 0;
  warn('aligned: this way is now the station\'s heading', 3000);
});

// --- calibration and settings ---

let calibrating = false;
$('calibrate').addEventListener('click', () => {
  if (mrdome.client?.send(messages.calibrateKey())) {
    calibrating = true;
    say(keyAnswer, 'calibrating on the next frame: keep the camera on bare cloth');
    keyAnswer.dataset.outcome = 'waiting';
  }
});

$('settings-toggle').addEventListener('click', () => {
  form.hidden = !form.hidden;
  $('settings-toggle').setAttribute('aria-expanded', String(!form.hidden));
  form.elements.name.value = settings.name;
  form.elements.session.value = settings.session;
  form.elements.key.value = settings.key;
  form.elements.fov.value = settings.fov;
  form.elements.quality.value = settings.quality;
  form.elements.station.value = settings.place.position.join(',');
  form.elements.heading.value = settings.place.headingDegrees;
});

form.addEventListener('submit', (e) => {
  e.preventDefault();
  const f = form.elements;
  const next = new URLSearchParams(location.search);
  for (const name of ['name', 'session', 'key', 'fov', 'quality', 'station', 'heading']) next.set(name, f[name].value);
  try {
    settings.place = station(next);
  } catch (err) {
    warn(err.message);
    return;
  }
  Object.assign(settings, {
    name: f.name.value, session: f.session.value, key: f.key.value.toLowerCase(),
    fov: Number(f.fov.value), quality: Number(f.quality.value),
  });
  history.replaceState(null, '', `?${next}`);
  form.hidden = true;
  connect();
});

// A frame given up on (the server drops some without reply) is followed by the next.
setInterval(pump, 100);
startCamera();
connect();
