// The display page, `/display`: a projector PC's full-screen view of its session's dome output,
// joined with the session's display token. It needs no keyboard: it reconnects by itself after
// any close (after one that reconnecting cannot fix, every 30 s, since nobody is there to fix
// it), and a click or tap goes full screen. Its state is `window.mrdome`.
//
// URL parameters: session, token (the display token), name.

import { MrdomeClient } from '../lib/client.js';
import { PALETTE, output } from '../lib/protocol.js';
import { FramePainter, socketUrl } from './common.js';

/** How long a display waits before trying again after a close that says not to. */
const UNATTENDED_RETRY_MS = 30000;

const view = document.getElementById('view');
const statusLine = document.getElementById('status');
const params = new URLSearchParams(location.search);
const painter = new FramePainter(view);

const client = new MrdomeClient({
  url: socketUrl(),
  hello: () => ({
    session: params.get('session') ?? 'demo',
    userName: params.get('name') ?? 'Dome display',
    // A display sends no camera, so its key colour keys nothing and conflicts with nobody.
    keyColor: PALETTE[0],
    token: params.get('token') ?? undefined,
    output: output('jpeg', 90),
  }),
});

const mrdome = {
  client,
  lastFrame: null,
  lastClose: null,
  get state() {
    return client.state;
  },
  get role() {
    return client.welcome?.role;
  },
  get drawn() {
    return painter.drawn;
  },
  viewPixels() {
    return view.getContext('2d').getImageData(0, 0, view.width, view.height);
  },
};
window.mrdome = mrdome;

let hideTimer = null;
function show(words, stay) {
  statusLine.textContent = words;
  statusLine.hidden = false;
  clearTimeout(hideTimer);
  if (!stay) hideTimer = setTimeout(() => { statusLine.hidden = true; }, 4000);
}

let wrongRole = null;

client.addEventListener('state', (e) => {
  statusLine.dataset.state = e.state;
  if (e.state === 'joined' && client.welcome.role !== 'display') {
    // The token gave another role (an open session makes any token a visitor's): leave, so
    // as not to stand in the session as a user, and try again later.
    wrongRole = `joined as ${client.welcome.role}: the token is not the session's display token`;
    client.close();
  } else if (e.state === 'joined') {
    wrongRole = null;
    show(`${e.words}: waiting for the dome's frames`, painter.drawn === 0);
  } else if (e.state === 'stopped' && (wrongRole || mrdome.lastClose?.code !== 1000)) {
    show(`${wrongRole ?? e.words}; trying again in ${UNATTENDED_RETRY_MS / 1000} s`, true);
    setTimeout(() => client.connect(), UNATTENDED_RETRY_MS);
  } else {
    show(e.words, true);
  }
});
client.addEventListener('closed', (e) => {
  mrdome.lastClose = e;
});
client.addEventListener('servererror', (e) => show(e.words, e.error.fatal));
client.addEventListener('frame', (e) => {
  mrdome.lastFrame = { sequence: Number(e.frame.sequence), width: e.frame.width, height: e.frame.height };
  painter.paint(e.frame).then((drawn) => {
    if (drawn && painter.drawn === 1) statusLine.hidden = true;
  }, (err) => show(`a frame did not decode: ${err.message}`, false));
});

document.addEventListener('click', () => {
  if (!document.fullscreenElement) document.documentElement.requestFullscreen?.().catch(() => {});
});

client.connect();
