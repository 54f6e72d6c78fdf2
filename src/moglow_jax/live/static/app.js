// The live page: a MoGlow character steered over a WebSocket (serve), or recorded motion played back (view).
// window.moglow holds the page's state (read by the browser test and handy in the console).
import * as THREE from './vendor/three.module.min.js';

const $ = (id) => document.getElementById(id);
const page = window.moglow = {
  mode: null, connected: false, frames: 0, root: [0, 0, 0], footprints: 0, errors: [], stats: null,
  fpsReceived: null, recording: null, steer: { speed: 0, turn: 0 }, view: null, ready: false, following: false,
};
const TURN_RATE = 0.8;  // rad/s for the turn keys
const RUN_SPEED = 2.6;  // m/s with Shift (the capture's running pace)

// ------------------------------------------------------------------------------------------------ scene
const renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
renderer.setPixelRatio(window.devicePixelRatio || 1);
$('scene').appendChild(renderer.domElement);
const scene = new THREE.Scene();
scene.background = new THREE.Color(0xe8ecf0);
scene.fog = new THREE.Fog(0xe8ecf0, 25, 60);
const camera = new THREE.PerspectiveCamera(50, 1, 0.1, 120);
scene.add(new THREE.HemisphereLight(0xffffff, 0x8090a0, 2.2));
const sun = new THREE.DirectionalLight(0xffffff, 1.6);
sun.position.set(3, 8, 2);
scene.add(sun);
// The ground: a 1 m grid drawn into a repeating texture (lines of a GridHelper vanish in software WebGL).
function gridTexture() {
  const c = document.createElement('canvas');
  c.width = c.height = 128;
  const g = c.getContext('2d');
  g.fillStyle = '#f3f5f7'; g.fillRect(0, 0, 128, 128);
  g.strokeStyle = '#aab4be'; g.lineWidth = 3; g.strokeRect(0, 0, 128, 128);
  const t = new THREE.CanvasTexture(c);
  t.wrapS = t.wrapT = THREE.RepeatWrapping;
  t.repeat.set(200, 200);
  t.anisotropy = 8;
  t.colorSpace = THREE.SRGBColorSpace;
  return t;
}
const ground = new THREE.Mesh(new THREE.PlaneGeometry(200, 200), new THREE.MeshBasicMaterial({ map: gridTexture() }));
ground.rotation.x = -Math.PI / 2;
scene.add(ground);

function resize() {
  renderer.setSize(window.innerWidth, window.innerHeight);
  camera.aspect = window.innerWidth / Math.max(window.innerHeight, 1);
  camera.updateProjectionMatrix();
}
window.addEventListener('resize', resize);
resize();

// A skeleton drawn as joint spheres and bone cylinders.
class Figure {
  constructor(parents, color) {
    this.parents = parents;
    this.bones = parents.map((p, j) => [p, j]).filter(([p]) => p >= 0);
    const material = new THREE.MeshStandardMaterial({ color, roughness: 0.6 });
    this.joints = new THREE.InstancedMesh(new THREE.SphereGeometry(0.028, 12, 8), material, parents.length);
    this.limbs = new THREE.InstancedMesh(new THREE.CylinderGeometry(0.018, 0.018, 1, 8), material, this.bones.length);
    this.joints.frustumCulled = this.limbs.frustumCulled = false;  // instances move far from their first bounds
    scene.add(this.joints, this.limbs);
    this.m = new THREE.Matrix4(); this.q = new THREE.Quaternion(); this.s = new THREE.Vector3();
    this.a = new THREE.Vector3(); this.b = new THREE.Vector3(); this.up = new THREE.Vector3(0, 1, 0);
  }
  set(p) {  // p: flat [x, y, z] per joint
    for (let j = 0; j < this.parents.length; j++) {
      this.m.makeTranslation(p[3 * j], p[3 * j + 1], p[3 * j + 2]);
      this.joints.setMatrixAt(j, this.m);
    }
    this.bones.forEach(([i, j], k) => {
      this.a.set(p[3 * i], p[3 * i + 1], p[3 * i + 2]);
      this.b.set(p[3 * j], p[3 * j + 1], p[3 * j + 2]);
      const d = this.b.clone().sub(this.a), len = d.length();
      this.q.setFromUnitVectors(this.up, len > 1e-9 ? d.divideScalar(len) : this.up);
      this.s.set(1, Math.max(len, 1e-6), 1);
      this.m.compose(this.a.clone().add(this.b).multiplyScalar(0.5), this.q, this.s);
      this.limbs.setMatrixAt(k, this.m);
    });
    this.joints.instanceMatrix.needsUpdate = true;
    this.limbs.instanceMatrix.needsUpdate = true;
  }
}

const MAX_PRINTS = 400;
const prints = new THREE.InstancedMesh(new THREE.BoxGeometry(0.09, 0.004, 0.2),
  new THREE.MeshBasicMaterial({ color: 0x37474f, transparent: true, opacity: 0.55 }), MAX_PRINTS);
prints.count = 0;
prints.frustumCulled = false;
scene.add(prints);
function addPrint(x, z, heading) {
  const m = new THREE.Matrix4().compose(new THREE.Vector3(x, 0.008, z),
    new THREE.Quaternion().setFromAxisAngle(new THREE.Vector3(0, 1, 0), heading), new THREE.Vector3(1, 1, 1));
  prints.setMatrixAt(page.footprints % MAX_PRINTS, m);
  page.footprints += 1;
  prints.count = Math.min(page.footprints, MAX_PRINTS);
  prints.instanceMatrix.needsUpdate = true;
}
function makeLine(color, max) {
  const g = new THREE.BufferGeometry();
  g.setAttribute('position', new THREE.BufferAttribute(new Float32Array(3 * max), 3));
  g.setDrawRange(0, 0);
  const line = new THREE.Line(g, new THREE.LineBasicMaterial({ color }));
  scene.add(line);
  line.setPoints = (pts) => {
    const a = g.attributes.position.array, n = Math.min(pts.length, max);
    for (let i = 0; i < n; i++) { a[3 * i] = pts[i][0]; a[3 * i + 1] = 0.015; a[3 * i + 2] = pts[i][1]; }
    g.attributes.position.needsUpdate = true;
    g.setDrawRange(0, n);
    g.computeBoundingSphere();
  };
  return line;
}
const aheadLine = makeLine(0x1565c0, 400);
const drawnLine = makeLine(0xef6c00, 2000);

// Follow camera: behind the target, turned by the right-button drag, zoomed by the wheel.
const cam = { target: new THREE.Vector3(0, 0.9, 0), heading: 0, yaw: 0, pitch: 0.3, distance: 4, follow: true };
function updateCamera(targetX, targetZ, heading, dt) {
  const k = 1 - Math.exp(-dt * 4);
  cam.target.x += (targetX - cam.target.x) * k;
  cam.target.z += (targetZ - cam.target.z) * k;
  let dh = heading - cam.heading;
  dh = Math.atan2(Math.sin(dh), Math.cos(dh));
  cam.heading += dh * (1 - Math.exp(-dt * 1.5));
  const a = cam.heading + cam.yaw, c = Math.cos(cam.pitch);
  camera.position.set(cam.target.x - cam.distance * Math.sin(a) * c, cam.target.y + cam.distance * Math.sin(cam.pitch),
    cam.target.z - cam.distance * Math.cos(a) * c);
  camera.lookAt(cam.target);
}
let dragging = null;
renderer.domElement.addEventListener('contextmenu', (e) => e.preventDefault());
renderer.domElement.addEventListener('pointerdown', (e) => {
  if (e.button === 2 || (page.mode === 'view' && e.button === 0)) dragging = { x: e.clientX, y: e.clientY };
  else if (e.button === 0 && drawing) startStroke(e);
});
window.addEventListener('pointermove', (e) => {
  if (dragging) {
    cam.yaw -= (e.clientX - dragging.x) * 0.005;
    cam.pitch = Math.min(1.4, Math.max(0.05, cam.pitch + (e.clientY - dragging.y) * 0.004));
    dragging = { x: e.clientX, y: e.clientY };
  } else if (stroke) extendStroke(e);
});
window.addEventListener('pointerup', () => { dragging = null; if (stroke) endStroke(); });
renderer.domElement.addEventListener('wheel', (e) => {
  cam.distance = Math.min(40, Math.max(1.5, cam.distance * Math.exp(e.deltaY * 0.001)));
  e.preventDefault();
}, { passive: false });

// ------------------------------------------------------------------------------------------------ live
let socket = null, figure = null, drawing = false, stroke = null;
const received = [];
function send(msg) { if (socket && socket.readyState === 1) socket.send(JSON.stringify(msg)); }
function showError(text) { page.errors.push(text); $('error').textContent = text; }
const fmt = (v, digits, unit = '') => (v === null || v === undefined ? '–' : v.toFixed(digits) + unit);

function groundPoint(e) {
  const r = renderer.domElement.getBoundingClientRect();
  const ray = new THREE.Raycaster();
  ray.setFromCamera(new THREE.Vector2(((e.clientX - r.left) / r.width) * 2 - 1, -((e.clientY - r.top) / r.height) * 2 + 1), camera);
  const hit = ray.intersectObject(ground)[0];
  return hit ? [hit.point.x, hit.point.z] : null;
}
function startStroke(e) { const p = groundPoint(e); if (p) { stroke = [p]; drawnLine.setPoints(stroke); } }
function extendStroke(e) {
  const p = groundPoint(e), last = stroke[stroke.length - 1];
  if (p && Math.hypot(p[0] - last[0], p[1] - last[1]) > 0.15 && stroke.length < 2000) { stroke.push(p); drawnLine.setPoints(stroke); }
}
let awaitingPath = false;  // a path was sent and the server has not begun it yet
function endStroke() {
  if (stroke.length >= 2) { send({ type: 'path', points: stroke, speed: parseFloat($('speed').value) }); awaitingPath = true; }
  stroke = null; setDrawing(false);
}
function setDrawing(on) { drawing = on; $('draw').classList.toggle('on', on); }
page.drawPath = (points, speed) => {  // the same from the console: page.drawPath([[2, 3], [4, 0]])
  drawnLine.setPoints(points); awaitingPath = true;
  send({ type: 'path', points, speed: speed || parseFloat($('speed').value) });
};

const keys = new Set();
function steerFromKeys() {
  const forward = keys.has('ArrowUp') || keys.has('KeyW');
  const stop = keys.has('ArrowDown') || keys.has('KeyS');
  const run = keys.has('ShiftLeft') || keys.has('ShiftRight');
  const left = keys.has('ArrowLeft') || keys.has('KeyA'), right = keys.has('ArrowRight') || keys.has('KeyD');
  const speed = forward && !stop ? (run ? RUN_SPEED : parseFloat($('speed').value)) : 0;
  return { speed, turn: (left ? TURN_RATE : 0) - (right ? TURN_RATE : 0) };
}
function steer(s) {
  if (Math.abs(s.speed - page.steer.speed) < 1e-3 && Math.abs(s.turn - page.steer.turn) < 1e-3) return;
  page.steer = s;
  drawnLine.setPoints([]);
  send({ type: 'steer', speed: s.speed, turn: s.turn });
}
const KEYS = ['ArrowUp', 'ArrowDown', 'ArrowLeft', 'ArrowRight', 'KeyW', 'KeyA', 'KeyS', 'KeyD', 'ShiftLeft', 'ShiftRight'];
window.addEventListener('keydown', (e) => {
  if (page.mode === 'view' && e.code === 'Space') { togglePlay(); e.preventDefault(); return; }
  if (page.mode !== 'live' || !KEYS.includes(e.code) || e.target.tagName === 'SELECT') return;
  keys.add(e.code); steer(steerFromKeys()); e.preventDefault();
});
window.addEventListener('keyup', (e) => { if (keys.delete(e.code) && page.mode === 'live') steer(steerFromKeys()); });
window.addEventListener('blur', () => { keys.clear(); if (page.mode === 'live') steer(steerFromKeys()); });
let padActive = false;
function pollGamepad() {
  const pad = navigator.getGamepads ? [...navigator.getGamepads()].find((p) => p) : null;
  if (!pad) return;
  const dead = (v) => (Math.abs(v) < 0.15 ? 0 : v);
  const ax = dead(pad.axes[0] || 0), ay = dead(pad.axes[1] || 0);
  if (ax || ay || padActive) {
    padActive = Boolean(ax || ay);
    steer({ speed: Math.round(Math.max(0, -ay) * RUN_SPEED * 20) / 20, turn: Math.round(-ax * TURN_RATE * 1.5 * 20) / 20 });
  }
}

function startLive(info) {
  document.body.className = 'live';
  $('mode').textContent = '· ' + info.run;
  figure = new Figure(info.parents, 0x3f6fb5);
  $('temperature').value = info.temperature;
  $('temperature-value').textContent = info.temperature;
  $('speed-value').textContent = $('speed').value;
  $('temperature').oninput = () => { $('temperature-value').textContent = $('temperature').value; send({ type: 'temperature', value: parseFloat($('temperature').value) }); };
  $('speed').oninput = () => { $('speed-value').textContent = $('speed').value; const s = steerFromKeys(); if (s.speed) steer(s); };
  if (info.styles) {
    $('styles').hidden = false;
    $('style').innerHTML = ['<option value="">mixture…</option>', ...info.styles.map((s) => `<option${s === 'normal' ? ' selected' : ''}>${s}</option>`)].join('');
    $('mixture').innerHTML = info.styles.map((s) => `<label>${s}<input type="range" min="0" max="1" step="0.05" value="${s === 'normal' ? 1 : 0}" data-style="${s}"></label>`).join('');
    $('mixture').hidden = true;
    const mixture = () => [...$('mixture').querySelectorAll('input')].filter((i) => parseFloat(i.value) > 0).map((i) => `${i.dataset.style}=${i.value}`).join(',');
    $('style').onchange = () => { $('mixture').hidden = $('style').value !== ''; send({ type: 'style', request: $('style').value || mixture() || 'normal' }); };
    $('mixture').oninput = () => { const m = mixture(); if (m) send({ type: 'style', request: m }); };
  }
  $('draw').onclick = () => setDrawing(!drawing);
  $('reset').onclick = () => send({ type: 'reset' });
  $('record').onclick = () => send({ type: 'record', on: !$('record').classList.contains('on') });
  const url = (location.protocol === 'https:' ? 'wss://' : 'ws://') + location.host + '/ws';
  socket = new WebSocket(url);
  socket.onopen = () => { page.connected = true; $('status').textContent = 'connected'; };
  socket.onclose = (e) => { page.connected = false; $('status').textContent = `disconnected (${e.code})`; };
  socket.onmessage = (e) => onMessage(JSON.parse(e.data));
  setInterval(() => { if (!document.hidden) send({ type: 'ping' }); }, 15000);
}

function onMessage(msg) {
  if (msg.type === 'frame') {
    figure.set(msg.positions);
    page.root = msg.root; page.frames += 1; page.following = msg.following;
    for (const [x, z] of msg.prints) addPrint(x, z, msg.root[2]);
    if (msg.ahead) aheadLine.setPoints(msg.ahead);
    if (msg.following) awaitingPath = false;
    if (!msg.following && !awaitingPath && !stroke && !drawing && drawnLine.geometry.drawRange.count) drawnLine.setPoints([]);
    const now = performance.now();
    received.push(now);
    while (received.length && now - received[0] > 2000) received.shift();
    page.fpsReceived = page.frames > 40 ? received.length / 2 : null;
    if (msg.stats) page.stats = msg.stats;
    page.ready = true;
  } else if (msg.type === 'error') {
    showError(msg.message);
  } else if (msg.type === 'hello') {
    page.session = msg.session;
  } else if (msg.type === 'reset') {
    page.footprints = 0; prints.count = 0; drawnLine.setPoints([]); page.steer = { speed: 0, turn: 0 };
  } else if (msg.type === 'recording') {
    $('record').classList.toggle('on', msg.state === 'on');
    $('record').textContent = msg.state === 'on' ? 'stop recording' : 'record';
    if (msg.state === 'ready') {
      page.recording = msg;
      const links = [['bvh', msg.bvh], ['samples.npz', msg.npz]].filter(([, href]) => href);
      $('downloads').innerHTML = (msg.note ? msg.note + '. ' : '') + `${msg.frames} frames: ` + links.map(([n, href]) => `<a href="${href}" download>${n}</a>`).join(' · ');
      $('downloads').querySelectorAll('a').forEach((a) => a.click());
    } else if (msg.state === 'empty') showError('record: nothing was recorded');
  }
}

// ------------------------------------------------------------------------------------------------ view
let motions = [], figures = [];
const view = page.view = { playing: true, time: 0, duration: 0 };
function togglePlay() { view.playing = !view.playing; $('play').textContent = view.playing ? 'pause' : 'play'; }
async function startView() {
  document.body.className = 'view';
  $('status').textContent = 'recorded motion';
  motions = (await (await fetch('/api/motion')).json()).motions;
  const colors = [0x3f6fb5, 0xc0632b, 0x4c9a57, 0x8e5aa8, 0x9e8f2a];
  figures = motions.map((m, i) => new Figure(m.parents, colors[i % colors.length]));
  view.duration = Math.max(...motions.map((m) => (m.frames.length - 1) / m.fps));
  $('names').innerHTML = motions.map((m, i) => `<div style="color:#${colors[i % colors.length].toString(16).padStart(6, '0')}">■ ${m.name}</div>`).join('');
  $('play').onclick = togglePlay;
  $('scrub').oninput = () => { view.time = parseFloat($('scrub').value) * view.duration; };
  page.connected = true;
}
function showView(dt) {
  if (view.playing) view.time = (view.time + dt * parseFloat($('rate').value)) % Math.max(view.duration, 1e-6);
  let cx = 0, cz = 0;
  motions.forEach((m, i) => {
    const f = Math.min(m.frames.length - 1, Math.floor(view.time * m.fps));
    figures[i].set(m.frames[f]);
    cx += m.frames[f][0] / motions.length; cz += m.frames[f][2] / motions.length;
  });
  page.frames = Math.floor(view.time * (motions[0] ? motions[0].fps : 1));
  $('scrub').value = view.duration ? view.time / view.duration : 0;
  $('clock').textContent = view.time.toFixed(1) + ' s';
  updateCamera(cx, cz, 0, dt);
}

// ------------------------------------------------------------------------------------------------ loop
let last = performance.now();
function animate(now) {
  const dt = Math.min(0.1, (now - last) / 1000);
  last = now;
  if (page.mode === 'live') {
    pollGamepad();
    updateCamera(page.root[0], page.root[1], page.root[2], dt);
    const s = page.stats || {};
    $('fps').textContent = fmt(page.fpsReceived, 1);
    $('step-median').textContent = fmt(s.step_ms_median, 2, ' ms');
    $('step-p99').textContent = fmt(s.step_ms_p99, 2, ' ms');
    $('stance').textContent = fmt(s.stance, 3);
    $('skating').textContent = fmt(s.skating, 3);
  } else if (page.mode === 'view') showView(dt);
  renderer.render(scene, camera);
  requestAnimationFrame(animate);
}

const info = await (await fetch('/api/info')).json();
page.mode = info.mode;
if (info.mode === 'live') startLive(info); else await startView();
requestAnimationFrame(animate);
