// motionsplice viewer: plays a /v1/stream pose stream with three.js and lets the user drag
// hand targets, which sends `update` messages mid-stream. All 3-D maths is three.js's; the
// stream carries world joint positions (positions: true), so the page needs no kinematics.
import * as THREE from "three";
import { OrbitControls } from "three/addons/controls/OrbitControls.js";

const HAND_COLORS = { left: 0x4fc3f7, right: 0xffb74d };
const LAYER_COLORS = { lower: 0x9e9e9e, trunk: 0xe0e0e0, left_arm: HAND_COLORS.left, right_arm: HAND_COLORS.right };
const UPDATE_INTERVAL_MS = 100; // throttle for updates while dragging

const params = new URLSearchParams(location.search);
const apiBase = new URL("..", location.href); // the viewer is served at <base>/viewer/
const token = params.get("token");

// Test hooks and state a person can inspect from the console.
const state = {
  connected: false, framesReceived: 0, updatesSent: 0, acks: [], errors: [],
  header: null, lastReport: null, ended: false, streams: 0,
};
window.__viewer = { state };

// -- scene ------------------------------------------------------------------------------
const stage = document.getElementById("stage");
const renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
renderer.setPixelRatio(window.devicePixelRatio || 1);
stage.appendChild(renderer.domElement);
const scene = new THREE.Scene();
scene.background = new THREE.Color(0x1d2026);
const camera = new THREE.PerspectiveCamera(45, 1, 0.05, 200);
// Beside and behind the character's left (+X) shoulder, looking along its path.
camera.position.set(3.0, 2.0, -2.4);
const orbit = new OrbitControls(camera, renderer.domElement);
orbit.target.set(0, 0.95, 1.2);
orbit.update();
scene.add(new THREE.HemisphereLight(0xffffff, 0x333344, 2.0));
const sun = new THREE.DirectionalLight(0xffffff, 1.5);
sun.position.set(3, 6, 2);
scene.add(sun);
scene.add(groundGrid(30, 0x4a5260, 0x7a8699));
scene.add(new THREE.AxesHelper(0.5)); // +X red (character's left at heading 0), +Y green, +Z blue

// A ground grid of 1 m segments rather than GridHelper's long lines: some software GL
// rasterisers (headless Chromium's SwiftShader) drop a whole line that crosses the near plane.
function groundGrid(halfSize, color, axisColor) {
  const points = [], colors = [];
  const minor = new THREE.Color(color), major = new THREE.Color(axisColor);
  for (let i = -halfSize; i <= halfSize; i += 1) {
    const c = i === 0 ? major : minor;
    for (let k = -halfSize; k < halfSize; k += 1) {
      points.push(i, 0, k, i, 0, k + 1, k, 0, i, k + 1, 0, i);
      for (let n = 0; n < 4; n += 1) colors.push(c.r, c.g, c.b);
    }
  }
  const g = new THREE.BufferGeometry();
  g.setAttribute("position", new THREE.Float32BufferAttribute(points, 3));
  g.setAttribute("color", new THREE.Float32BufferAttribute(colors, 3));
  return new THREE.LineSegments(g, new THREE.LineBasicMaterial({ vertexColors: true }));
}

const figure = new THREE.Group();
scene.add(figure);
let jointMeshes = [];
let boneLines = null;
let parents = [];
let jointNames = [];

function resize() {
  const w = stage.clientWidth, h = stage.clientHeight;
  renderer.setSize(w, h);
  camera.aspect = w / Math.max(h, 1);
  camera.updateProjectionMatrix();
}
window.addEventListener("resize", resize);
resize();

function buildFigure(header) {
  figure.clear();
  const joints = header.skeleton.joints;
  parents = joints.map((j) => j.parent);
  jointNames = joints.map((j) => j.name);
  const sphere = new THREE.SphereGeometry(0.025, 12, 8);
  jointMeshes = joints.map((j) => {
    const m = new THREE.Mesh(sphere, new THREE.MeshStandardMaterial({ color: LAYER_COLORS[j.layer] ?? 0xffffff }));
    figure.add(m);
    return m;
  });
  const segments = joints.filter((j) => j.parent >= 0).length;
  const geometry = new THREE.BufferGeometry();
  geometry.setAttribute("position", new THREE.BufferAttribute(new Float32Array(segments * 6), 3));
  const colors = new Float32Array(segments * 6);
  let k = 0;
  joints.forEach((j) => {
    if (j.parent < 0) return;
    const c = new THREE.Color(LAYER_COLORS[j.layer] ?? 0xffffff);
    colors.set([c.r, c.g, c.b, c.r, c.g, c.b], k * 6);
    k += 1;
  });
  geometry.setAttribute("color", new THREE.BufferAttribute(colors, 3));
  boneLines = new THREE.LineSegments(geometry, new THREE.LineBasicMaterial({ vertexColors: true }));
  figure.add(boneLines);
}

// The camera follows the character over the ground (the user can still orbit around it).
// While a target is dragged, or while "camera follows" is off, it holds still, so a marker
// stays where the cursor is; then it catches up with the character.
const followInput = document.getElementById("follow");
let followed = null;
function follow(pos) {
  const hips = pos[0];
  if (dragging || !followInput.checked) return;
  if (followed) {
    const dx = hips[0] - followed[0], dz = hips[2] - followed[2];
    camera.position.x += dx; camera.position.z += dz;
    orbit.target.x += dx; orbit.target.z += dz;
    orbit.update();
  }
  followed = hips;
}

function showPose(pos) {
  follow(pos);
  pos.forEach((p, j) => jointMeshes[j]?.position.set(p[0], p[1], p[2]));
  const attr = boneLines.geometry.getAttribute("position");
  let k = 0;
  for (let j = 0; j < pos.length; j += 1) {
    const p = parents[j];
    if (p < 0) continue;
    attr.setXYZ(2 * k, pos[p][0], pos[p][1], pos[p][2]);
    attr.setXYZ(2 * k + 1, pos[j][0], pos[j][1], pos[j][2]);
    k += 1;
  }
  attr.needsUpdate = true;
  boneLines.geometry.computeBoundingSphere();
  updateHullFrame(pos);
}

// -- targets and dragging -----------------------------------------------------------------
const markers = {};
for (const hand of ["left", "right"]) {
  const m = new THREE.Mesh(
    new THREE.SphereGeometry(0.06, 20, 14),
    new THREE.MeshStandardMaterial({ color: HAND_COLORS[hand], emissive: HAND_COLORS[hand], emissiveIntensity: 0.35 }),
  );
  m.userData.hand = hand;
  m.visible = false;
  // A larger invisible proxy makes the marker easy to grab while the camera follows the walker.
  const grab = new THREE.Mesh(new THREE.SphereGeometry(0.2, 12, 8), new THREE.MeshBasicMaterial({ visible: false }));
  grab.userData.hand = hand;
  m.add(grab);
  scene.add(m);
  markers[hand] = m;
}

function parseVec(text) {
  const parts = text.split(",").map((s) => Number(s.trim()));
  return parts.length === 3 && parts.every(Number.isFinite) ? parts : null;
}

function syncMarkersFromInputs() {
  for (const hand of ["left", "right"]) {
    const v = parseVec(document.getElementById(`${hand}-target`).value);
    const acting = document.getElementById(`${hand}-action`).value !== "";
    markers[hand].visible = Boolean(v) && acting;
    if (v) markers[hand].position.set(...v);
  }
}

const raycaster = new THREE.Raycaster();
const pointer = new THREE.Vector2();
const dragPlane = new THREE.Plane();
const dragPoint = new THREE.Vector3();
let dragging = null;
let lastUpdateSent = 0;

function setPointer(event) {
  const rect = renderer.domElement.getBoundingClientRect();
  pointer.set(((event.clientX - rect.left) / rect.width) * 2 - 1, -((event.clientY - rect.top) / rect.height) * 2 + 1);
  raycaster.setFromCamera(pointer, camera);
}

renderer.domElement.addEventListener("pointerdown", (event) => {
  setPointer(event);
  const hits = raycaster.intersectObjects(Object.values(markers).filter((m) => m.visible), true);
  if (!hits.length) return;
  dragging = markers[hits[0].object.userData.hand];
  orbit.enabled = false;
  // Drag in the plane facing the camera through the marker.
  dragPlane.setFromNormalAndCoplanarPoint(camera.getWorldDirection(new THREE.Vector3()).negate(), dragging.position);
  renderer.domElement.setPointerCapture(event.pointerId);
});

renderer.domElement.addEventListener("pointermove", (event) => {
  if (!dragging) return;
  setPointer(event);
  if (raycaster.ray.intersectPlane(dragPlane, dragPoint)) {
    dragging.position.copy(dragPoint);
    writeTargetInput(dragging.userData.hand);
    if (performance.now() - lastUpdateSent > UPDATE_INTERVAL_MS) sendUpdate(dragging.userData.hand);
  }
});

renderer.domElement.addEventListener("pointerup", () => {
  if (!dragging) return;
  sendUpdate(dragging.userData.hand); // the final position always goes out
  dragging = null;
  orbit.enabled = true;
});

function writeTargetInput(hand) {
  const p = markers[hand].position;
  document.getElementById(`${hand}-target`).value = [p.x, p.y, p.z].map((v) => v.toFixed(3)).join(", ");
}

function sendUpdate(hand) {
  if (!socket || socket.readyState !== WebSocket.OPEN || state.ended) return;
  const p = markers[hand].position;
  socket.send(JSON.stringify({ type: "update", hand, target: [p.x, p.y, p.z] }));
  state.updatesSent += 1;
  lastUpdateSent = performance.now();
}

// For tests: where a marker is on screen (CSS pixels, page coordinates).
// Where a world point (x, y, z) is on screen, for tests that drag by a world distance.
window.__viewer.worldToScreen = (x, y, z) => {
  const v = new THREE.Vector3(x, y, z).project(camera);
  const rect = renderer.domElement.getBoundingClientRect();
  return { x: rect.left + ((v.x + 1) / 2) * rect.width, y: rect.top + ((1 - v.y) / 2) * rect.height };
};
window.__viewer.markerScreenPosition = (hand) => window.__viewer.worldToScreen(...markers[hand].position.toArray());
window.__viewer.markerPosition = (hand) => markers[hand].position.toArray();
window.__viewer.dragging = () => dragging !== null;
window.__viewer.markerOnCanvas = (hand) => {
  const p = window.__viewer.markerScreenPosition(hand);
  const r = renderer.domElement.getBoundingClientRect();
  return p.x > r.left + 20 && p.x < r.right - 20 && p.y > r.top + 20 && p.y < r.bottom - 60;
};

// -- hulls (character frame -> world, following the figure) --------------------------------
const hullGroup = new THREE.Group();
hullGroup.visible = false;
scene.add(hullGroup);

async function loadHulls() {
  hullGroup.clear();
  const height = state.request?.character?.height_m;
  for (const hand of ["left", "right"]) {
    const action = document.getElementById(`${hand}-action`).value || "reach";
    const query = new URLSearchParams({ action });
    if (height) query.set("height", String(height));
    const res = await api(`v1/action-spaces/${hand}?${query}`);
    if (!res.ok) continue;
    const hull = await res.json();
    const edges = new Set();
    const pts = [];
    for (const t of hull.tetrahedra) {
      for (let a = 0; a < 4; a += 1) {
        for (let b = a + 1; b < 4; b += 1) {
          const key = Math.min(t[a], t[b]) + ":" + Math.max(t[a], t[b]);
          if (edges.has(key)) continue;
          edges.add(key);
          pts.push(...hull.vertices[t[a]], ...hull.vertices[t[b]]);
        }
      }
    }
    const g = new THREE.BufferGeometry();
    g.setAttribute("position", new THREE.BufferAttribute(new Float32Array(pts), 3));
    hullGroup.add(new THREE.LineSegments(g, new THREE.LineBasicMaterial({ color: HAND_COLORS[hand], transparent: true, opacity: 0.35 })));
  }
}

function updateHullFrame(pos) {
  if (!hullGroup.visible) return;
  const hips = jointNames.indexOf("Hips");
  const lhip = jointNames.indexOf("LeftUpLeg"), rhip = jointNames.indexOf("RightUpLeg");
  if (hips < 0 || lhip < 0 || rhip < 0) return;
  // Character frame: root's ground projection, heading from the hips' left-right axis.
  const left = new THREE.Vector3(...pos[lhip]).sub(new THREE.Vector3(...pos[rhip]));
  hullGroup.position.set(pos[hips][0], 0, pos[hips][2]);
  hullGroup.rotation.set(0, Math.atan2(-left.z, left.x), 0);
}

document.getElementById("show-hulls").addEventListener("change", async (e) => {
  hullGroup.visible = e.target.checked;
  if (hullGroup.visible) await loadHulls();
});

// -- the stream ---------------------------------------------------------------------------
let socket = null;

function api(path, init) {
  const headers = token ? { Authorization: `Bearer ${token}` } : {};
  return fetch(new URL(path, apiBase), { ...init, headers });
}

function buildRequest() {
  const request = {
    locomotion: document.getElementById("locomotion").value,
    duration_s: Number(document.getElementById("duration").value) || 6,
    on_unreachable: "clamp",
  };
  for (const hand of ["left", "right"]) {
    const action = document.getElementById(`${hand}-action`).value;
    if (!action) continue;
    const target = parseVec(document.getElementById(`${hand}-target`).value);
    request[hand] = target ? { action, target } : { action };
  }
  return request;
}

function setStatus(text) {
  document.getElementById("status").textContent = text;
}

function describeReport(report) {
  const lines = [];
  for (const [hand, info] of Object.entries(report?.hands ?? {})) {
    const err = info.contact_error_m;
    lines.push(`${hand}: ${info.action}` + (err == null ? "" : `  contact error ${(err * 100).toFixed(1)} cm`));
  }
  return lines.join("\n");
}

function startStream() {
  if (socket) socket.close(1000, "restart");
  syncMarkersFromInputs();
  state.request = buildRequest();
  state.ended = false;
  state.framesReceived = 0;
  const url = new URL("v1/stream", apiBase);
  url.protocol = location.protocol === "https:" ? "wss:" : "ws:";
  if (token) url.searchParams.set("token", token);
  const ws = new WebSocket(url);
  socket = ws;
  ws.onopen = () => {
    state.connected = true;
    state.streams += 1;
    ws.send(JSON.stringify({ type: "start", request: state.request, encoding: "json", pace: "realtime", positions: true }));
  };
  ws.onmessage = (event) => {
    const msg = JSON.parse(event.data);
    if (msg.type === "header") {
      state.header = msg;
      buildFigure(msg);
      if (hullGroup.visible) loadHulls();
    } else if (msg.type === "frame") {
      state.framesReceived += 1;
      state.t = msg.t;
      showPose(msg.pos);
      if (state.framesReceived % 6 === 0) {
        setStatus(`frame ${msg.seq + 1} / ${state.header.frame_count}  t=${msg.t.toFixed(2)} s\nupdates sent ${state.updatesSent}, acked ${state.acks.length}`);
      }
    } else if (msg.type === "ack") {
      state.acks.push(msg);
    } else if (msg.type === "end") {
      state.ended = true;
      state.lastReport = msg.report;
      setStatus(`done: ${msg.frames_sent ?? state.framesReceived} frames\n` + describeReport(msg.report));
      if (document.getElementById("loop").checked) setTimeout(() => { if (socket === ws) startStream(); }, 1500);
    } else if (msg.type === "error") {
      state.errors.push(msg);
      setStatus(`error ${msg.code}: ${msg.message}`);
    }
  };
  ws.onclose = (event) => {
    if (socket === ws) state.connected = false;
    if (event.code !== 1000 && event.code !== 1005) setStatus(`closed ${event.code}: ${event.reason}`);
  };
}
window.__viewer.startStream = startStream;

async function init() {
  const res = await api("v1/clips");
  if (!res.ok) {
    setStatus(`cannot list clips: HTTP ${res.status}`);
    return;
  }
  const clips = await res.json();
  const loco = document.getElementById("locomotion");
  for (const c of clips.locomotion) loco.add(new Option(`${c.id} (${c.speed_mps.toFixed(1)} m/s)`, c.id));
  loco.value = clips.locomotion.some((c) => c.id === "walk") ? "walk" : clips.locomotion[0]?.id;
  for (const hand of ["left", "right"]) {
    const select = document.getElementById(`${hand}-action`);
    select.add(new Option("(locomotion arm swing)", ""));
    for (const a of clips.actions.filter((x) => x.hand === hand)) select.add(new Option(`${a.id} (${a.kind})`, a.id));
  }
  document.getElementById("left-action").value = clips.actions.some((a) => a.hand === "left" && a.id === "reach") ? "reach" : "";
  document.getElementById("right-action").value = clips.actions.some((a) => a.hand === "right" && a.id === "drink") ? "drink" : "";
  for (const id of ["left-target", "right-target", "left-action", "right-action"]) {
    document.getElementById(id).addEventListener("change", syncMarkersFromInputs);
  }
  document.getElementById("start").addEventListener("click", startStream);
  syncMarkersFromInputs();
  window.__viewer.ready = true;
  if (params.get("autostart") !== "0") startStream();
}

function animate() {
  requestAnimationFrame(animate);
  renderer.render(scene, camera);
}
animate();
init();
