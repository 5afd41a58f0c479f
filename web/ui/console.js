// The operator console, `/console`: one session's users, lights, phantoms, scene, show and kiosk
// links, through the operator API (`/api/v1/`, documented at `/api/v1/openapi.json`) with the
// session's operator token. The token comes from the form, or from the URL's fragment
// (`#token=...`, which never reaches a server log), and is kept for this tab only.
// Its state is `window.mrdome`.

import { Chart, say } from './common.js';

const $ = (id) => document.getElementById(id);
const SVG = 'http://www.w3.org/2000/svg';
const notice = $('notice');
const statusLine = $('status');
const top = $('top');

const mrdome = {
  token: new URLSearchParams(location.hash.slice(1)).get('token') ?? sessionStorage.getItem('mrdome-operator-token') ?? '',
  session: null,
  users: [],
  lights: [],
  phantoms: [],
  revision: 0,
  selected: null,
  show: null,
  polls: 0,
  minted: null,
};
window.mrdome = mrdome;

const fpsChart = new Chart($('fps-chart'), { unit: 'frames a second' });
const latencyChart = new Chart($('latency-chart'), { unit: 'latency, ms' });

let noticeTimer = null;
function warn(text) {
  say(notice, text);
  clearTimeout(noticeTimer);
  noticeTimer = setTimeout(() => say(notice, ''), 8000);
}

/** One API call; a refusal throws with the API's own words. */
async function api(method, path, body) {
  const response = await fetch(`/api/v1${path}`, {
    method,
    headers: {
      authorization: `Bearer ${mrdome.token}`,
      ...(body === undefined ? {} : { 'content-type': 'application/json' }),
    },
    body: body === undefined ? undefined : JSON.stringify(body),
  });
  if (response.status === 204) return null;
  const answer = await response.json().catch(() => null);
  // One revision counts every edit of the session's shared state: keep the newest seen, so
  // that the next edit is made on it.
  if (response.ok && Number.isInteger(answer?.revision)) mrdome.revision = Math.max(mrdome.revision, answer.revision);
  if (!response.ok) {
    const error = new Error(answer?.error?.message ?? `${method} ${path}: HTTP ${response.status}`);
    error.code = answer?.error?.code;
    error.status = response.status;
    throw error;
  }
  return answer;
}

const sessionPath = () => `/sessions/${encodeURIComponent(mrdome.session)}`;

// --- signing in and choosing a session ---

async function open() {
  try {
    const sessions = await api('GET', '/sessions');
    sessionStorage.setItem('mrdome-operator-token', mrdome.token);
    const select = $('session');
    select.replaceChildren(...sessions.map((s) => new Option(`${s.name} (${s.users} users)`, s.name)));
    mrdome.session = sessions.some((s) => s.name === mrdome.session) ? mrdome.session : sessions[0].name;
    select.value = mrdome.session;
    statusLine.textContent = `operating ${sessions.map((s) => s.name).join(', ')}`;
    await refreshAll();
  } catch (err) {
    statusLine.textContent = err.status === 401 ? 'that token operates no session here' : `cannot reach the API: ${err.message}`;
  }
}

$('login').addEventListener('submit', (e) => {
  e.preventDefault();
  mrdome.token = $('token').value.trim();
  open();
});
$('session').addEventListener('change', (e) => {
  mrdome.session = e.target.value;
  mrdome.selected = null;
  mrdome.revision = 0;
  fpsChart.keep(new Set());
  latencyChart.keep(new Set());
  refreshAll();
});

async function refreshAll() {
  await Promise.all([refreshUsers(), refreshLights(), refreshPhantoms(), refreshScene(), refreshShow()]);
}

// --- users and the charts ---

const COLOURS = ['#4fc3f7', '#ffb74d', '#aed581', '#f06292', '#ba68c8', '#fff176'];

async function refreshUsers() {
  if (!mrdome.session) return;
  const users = await api('GET', `${sessionPath()}/users`);
  mrdome.users = users;
  mrdome.polls += 1;
  const now = performance.now() / 1000;
  const names = new Set();
  const rows = users.map((u, i) => {
    const label = `${u.id} ${u.name}`;
    names.add(label);
    if (u.role === 'visitor' || u.role === 'operator') {
      fpsChart.add(label, COLOURS[i % COLOURS.length], now, u.fps);
      latencyChart.add(label, COLOURS[i % COLOURS.length], now, u.latency_ms);
    }
    const row = document.createElement('tr');
    row.dataset.user = String(u.id);
    const swatch = document.createElement('span');
    swatch.className = 'swatch';
    swatch.style.background = u.key_color;
    // How much of their frame the key cannot tell from the cloth: a jacket that matches their light.
    const ambiguous = u.ambiguous == null ? '–' : `${(100 * u.ambiguous).toFixed(1)} %`;
    const cells = [String(u.id), u.name, u.role, swatch, u.fps.toFixed(1), `${u.latency_ms.toFixed(0)} ms`, String(u.frames), ambiguous];
    for (const c of cells) {
      const td = document.createElement('td');
      if (typeof c === 'string') td.textContent = c;
      else td.append(c, ` ${u.key_color}`);
      row.append(td);
    }
    const remove = document.createElement('button');
    remove.textContent = 'Remove';
    remove.addEventListener('click', () => removeUser(u));
    const td = document.createElement('td');
    td.append(remove);
    row.append(td);
    return row;
  });
  $('users').tBodies[0].replaceChildren(...rows);
  fpsChart.keep(names);
  latencyChart.keep(names);
  fpsChart.draw(now);
  latencyChart.draw(now);
}

async function removeUser(user) {
  try {
    await api('DELETE', `${sessionPath()}/users/${user.id}`);
    warn(`removed ${user.name} (user ${user.id})`);
    await refreshUsers();
  } catch (err) {
    warn(err.message);
  }
}

setInterval(() => {
  if (mrdome.session) refreshUsers().catch((err) => { statusLine.textContent = `lost the API: ${err.message}`; });
}, 1000);

// --- scene and show ---

async function refreshScene() {
  const now = await api('GET', `${sessionPath()}/scene`);
  $('scene').replaceChildren(...now.scenes.map((s) => new Option(s, s)));
  $('scene').value = now.scene;
}

$('scene').addEventListener('change', async (e) => {
  try {
    await api('PUT', `${sessionPath()}/scene`, { scene: e.target.value });
    await refreshAll();
  } catch (err) {
    warn(err.message);
  }
});

async function refreshShow() {
  mrdome.show = (await api('GET', `${sessionPath()}/show`)).show;
  $('show').textContent = mrdome.show === 'running' ? 'Stop the show' : 'Start the show';
}

$('show').addEventListener('click', async () => {
  try {
    await api('PUT', `${sessionPath()}/show`, { show: mrdome.show === 'running' ? 'stopped' : 'running' });
    await refreshShow();
  } catch (err) {
    warn(err.message);
  }
});

// --- the top view: lights and phantoms ---

async function refreshLights() {
  const answer = await api('GET', `${sessionPath()}/lights`);
  mrdome.lights = answer.lights;
  mrdome.revision = answer.revision;
  drawTop();
  editLight();
}

/** Users' flashlights are theirs: listed, never edited here. */
const isFlashlight = (light) => light.id.startsWith('flashlight-');

/** `v` turned by the unit quaternion `q` ([x, y, z, w]). */
function rotate([qx, qy, qz, w], [vx, vy, vz]) {
  const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
  const q = [qx, qy, qz];
  const t = cross(q, [vx, vy, vz]).map((c) => 2 * c);
  const qt = cross(q, t);
  return [vx + w * t[0] + qt[0], vy + w * t[1] + qt[1], vz + w * t[2] + qt[2]];
}

/** A phantom's outline seen from above, as world [x, z] points, and a line describing it. */
function footprint(p) {
  if (p.quad) {
    const [x, y, z] = p.quad.center;
    const [sx, sz] = p.quad.size;
    const corners = [[-1, -1], [1, -1], [1, 1], [-1, 1]].map(([a, b]) => [x + (a * sx) / 2, z + (b * sz) / 2]);
    return { corners, text: `${p.id}: ${sx} x ${sz} m at (${x}, ${y}, ${z})` };
  }
  if (p.box) {
    const [x, y, z] = p.box.center;
    const [sx, sy, sz] = p.box.size;
    const yaw = ((p.box.yaw_degrees ?? 0) * Math.PI) / 180;
    // Turned about +y: x' = x cos + z sin, z' = -x sin + z cos.
    const corners = [[-1, -1], [1, -1], [1, 1], [-1, 1]].map(([a, b]) => {
      const [u, v] = [(a * sx) / 2, (b * sz) / 2];
      return [x + u * Math.cos(yaw) + v * Math.sin(yaw), z - u * Math.sin(yaw) + v * Math.cos(yaw)];
    });
    return { corners, text: `${p.id}: box ${sx} x ${sy} x ${sz} m at (${x}, ${y}, ${z})` };
  }
  const { pose, points } = p.polygon;
  const corners = points.map((q) => {
    const w = rotate(pose.orientation, q);
    return [pose.position[0] + w[0], pose.position[2] + w[2]];
  });
  const at = pose.position.map((v) => v.toFixed(2)).join(', ');
  return { corners, text: `${p.id}: ${p.kind ?? 'polygon'} of ${points.length} points at (${at})` };
}

async function refreshPhantoms() {
  const answer = await api('GET', `${sessionPath()}/phantoms`);
  mrdome.phantoms = answer.phantoms;
  $('phantoms').replaceChildren(...answer.phantoms.map((p) => {
    const li = document.createElement('li');
    li.textContent = footprint(p).text;
    return li;
  }));
  drawTop();
}

function svg(name, attributes) {
  const element = document.createElementNS(SVG, name);
  for (const [k, v] of Object.entries(attributes)) element.setAttribute(k, String(v));
  return element;
}

/** Where a pointer event lands in the top view's metres (x, z). */
function metres(event) {
  const point = top.createSVGPoint();
  point.x = event.clientX;
  point.y = event.clientY;
  const at = point.matrixTransform(top.getScreenCTM().inverse());
  return [at.x, at.y];
}

function drawTop() {
  let extent = 3;
  for (const l of mrdome.lights) if (l.position) extent = Math.max(extent, Math.abs(l.position[0]) + 1, Math.abs(l.position[2]) + 1);
  for (const p of mrdome.phantoms) {
    for (const [x, z] of footprint(p).corners) extent = Math.max(extent, Math.abs(x) + 1, Math.abs(z) + 1);
  }
  top.setAttribute('viewBox', `${-extent} ${-extent} ${2 * extent} ${2 * extent}`);
  const items = [svg('circle', { cx: 0, cy: 0, r: extent * 0.95, class: 'dome' })];
  for (let m = -Math.floor(extent); m <= extent; m += 1) {
    items.push(svg('line', { x1: m, y1: -extent, x2: m, y2: extent, class: 'grid' }));
    items.push(svg('line', { x1: -extent, y1: m, x2: extent, y2: m, class: 'grid' }));
  }
  for (const p of mrdome.phantoms) {
    const points = footprint(p).corners.map(([x, z]) => `${x},${z}`).join(' ');
    items.push(svg('polygon', { points, class: 'phantom', 'data-phantom': p.id }));
  }
  for (const l of mrdome.lights) {
    if (!l.position || isFlashlight(l)) continue;
    const [x, , z] = l.position;
    const group = svg('g', { class: `light${l.id === mrdome.selected ? ' selected' : ''}`, 'data-light': l.id });
    group.append(svg('circle', { cx: x, cy: z, r: extent * 0.04 }));
    const label = svg('text', { x: x + extent * 0.05, y: z - extent * 0.05, 'font-size': extent * 0.06 });
    label.textContent = l.id;
    group.append(label);
    group.addEventListener('pointerdown', (e) => dragLight(e, l, group));
    items.push(group);
  }
  top.replaceChildren(...items);
  // Every light by name, directional ones (which have no place) and flashlights included.
  $('light-list').replaceChildren(...mrdome.lights.map((l) => {
    const li = document.createElement('li');
    if (isFlashlight(l)) {
      li.textContent = `${l.id} (a user's flashlight)`;
      return li;
    }
    const pick = document.createElement('button');
    pick.textContent = `${l.kind} ${l.id}`;
    pick.className = l.id === mrdome.selected ? 'selected' : '';
    pick.addEventListener('click', () => {
      mrdome.selected = l.id;
      drawTop();
      editLight();
    });
    li.append(pick);
    return li;
  }));
}

function dragLight(event, light, group) {
  event.preventDefault();
  mrdome.selected = light.id;
  const circle = group.querySelector('circle');
  const label = group.querySelector('text');
  const start = [...light.position];
  top.setPointerCapture(event.pointerId);
  const move = (e) => {
    const [x, z] = metres(e);
    circle.setAttribute('cx', x);
    circle.setAttribute('cy', z);
    label.setAttribute('x', x);
    label.setAttribute('y', z);
    light.position = [x, start[1], z];
  };
  const up = async () => {
    top.removeEventListener('pointermove', move);
    top.removeEventListener('pointerup', up);
    light.position = light.position.map((c) => Math.round(c * 1000) / 1000);
    if (light.position.every((c, i) => c === start[i])) {
      drawTop();
      editLight();
      return;
    }
    await saveLight(light);
  };
  top.addEventListener('pointermove', move);
  top.addEventListener('pointerup', up);
}

async function saveLight(light) {
  try {
    const answer = await api('PUT', `${sessionPath()}/lights/${encodeURIComponent(light.id)}`, { light, base_revision: mrdome.revision });
    mrdome.lights = answer.lights;
  } catch (err) {
    warn(err.code === 'conflict' ? 'the lights changed meanwhile; showing them as they are now' : err.message);
    await refreshLights();
    return;
  }
  drawTop();
  editLight();
}

/** Fields for every setting of the selected light but its kind and id. */
function editLight() {
  const editor = $('light-editor');
  const light = mrdome.lights.find((l) => l.id === mrdome.selected);
  if (!light || isFlashlight(light)) {
    editor.replaceChildren();
    return;
  }
  const form = document.createElement('form');
  const heading = document.createElement('h3');
  heading.textContent = `${light.kind} light ${light.id}`;
  form.append(heading);
  for (const [key, value] of Object.entries(light)) {
    if (key === 'kind' || key === 'id') continue;
    const label = document.createElement('label');
    label.textContent = `${key} `;
    const input = document.createElement('input');
    input.name = key;
    if (typeof value === 'boolean') {
      input.type = 'checkbox';
      input.checked = value;
    } else if (Array.isArray(value)) {
      input.value = value.join(', ');
    } else {
      input.type = 'number';
      input.step = 'any';
      input.value = value;
    }
    label.append(input);
    form.append(label);
  }
  const save = document.createElement('button');
  save.type = 'submit';
  save.textContent = 'Save';
  const remove = document.createElement('button');
  remove.type = 'button';
  remove.textContent = 'Remove this light';
  remove.addEventListener('click', async () => {
    try {
      const answer = await api('DELETE', `${sessionPath()}/lights/${encodeURIComponent(light.id)}?base_revision=${mrdome.revision}`);
      mrdome.lights = answer.lights;
      mrdome.revision = answer.revision;
      mrdome.selected = null;
      drawTop();
      editLight();
    } catch (err) {
      warn(err.message);
    }
  });
  form.append(save, remove);
  form.addEventListener('submit', (e) => {
    e.preventDefault();
    const edited = { ...light };
    for (const input of form.querySelectorAll('input')) {
      const old = light[input.name];
      if (typeof old === 'boolean') edited[input.name] = input.checked;
      else if (Array.isArray(old)) edited[input.name] = input.value.split(',').map(Number);
      else edited[input.name] = Number(input.value);
    }
    saveLight(edited);
  });
  editor.replaceChildren(form);
}

$('add-light').addEventListener('click', () => {
  let n = 1;
  while (mrdome.lights.some((l) => l.id === `lamp-${n}`)) n += 1;
  const light = { kind: 'point', id: `lamp-${n}`, position: [0, 2, 1], color: [1, 0.9, 0.8], intensity: 5, radius: 6 };
  mrdome.selected = light.id;
  saveLight(light);
});

// --- kiosk links ---

$('kiosk').addEventListener('submit', async (e) => {
  e.preventDefault();
  const f = e.target.elements;
  const page = new URL('/', location.origin);
  page.searchParams.set('session', mrdome.session);
  page.searchParams.set('station', f.station.value);
  page.searchParams.set('heading', f.heading.value);
  try {
    const minted = await api('POST', `${sessionPath()}/tokens`, { ttl_s: Number(f.minutes.value) * 60, link: page.href });
    mrdome.minted = minted;
    const figure = $('qr');
    figure.querySelector('img').src = `data:image/svg+xml;base64,${btoa(minted.qr_svg)}`;
    const a = figure.querySelector('a');
    a.href = minted.link;
    a.textContent = `${minted.link} (valid ${Math.round(minted.expires_in_s / 60)} min, once)`;
    figure.hidden = false;
  } catch (err) {
    warn(err.message);
  }
});

$('token').value = mrdome.token;
if (mrdome.token) open();
