// catfree3d annotate: the page. Plain JS, no build step. The server owns all state; the page shows it, sends one
// request per edit (with the revision it last saw) and redraws from the answer.
// Frames: camera x right, y down, z forward (m); boxes' corners in Omni3D order; pixels with centres at integers.
"use strict";

const EDGES = [[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4], [0, 4], [1, 5], [2, 6], [3, 7]];
const FRONT = [1, 2, 6, 5];          // the local +x face
const FOOTPRINT = [3, 2, 6, 7];      // the bottom face (local +y is down)
const NEAR = 0.05;                   // m: edges are clipped at z = NEAR before projecting
const COLORS = { pending: "#f0c040", accepted: "#50d050", rejected: "#d05050" };

const S = {                          // the page's state (window.cf3d, read by the browser tests)
  revision: 0, settings: null, images: [], index: 0, image: null, items: [], selected: null,
  scale: 1, img: new Image(), drawn: {}, preview: null, mouse: null, busy: 0,
};
window.cf3d = S;

const $ = (id) => document.getElementById(id);
const canvas = $("image-canvas"), ctx = canvas.getContext("2d");

// ------------------------------------------------------------------------------------------------ server

async function api(method, path, body) {
  S.busy += 1;
  try {
    const res = await fetch(path, {
      method, headers: body ? { "Content-Type": "application/json" } : {},
      body: body ? JSON.stringify(body) : undefined,
    });
    const data = await res.json().catch(() => ({}));
    if (res.status === 409) {
      say("changed in another tab: reloaded (" + (data.detail || "conflict") + ")");
      await loadImage(S.index);
      throw new Error("conflict");
    }
    if (!res.ok) { say("error: " + (data.detail || res.status)); throw new Error(data.detail || res.status); }
    return data;
  } finally { S.busy -= 1; }
}

function say(text) { $("status-line").textContent = text; }

async function loadState() {
  const st = await api("GET", "/api/state");
  S.revision = st.revision; S.settings = st.settings; S.images = st.images;
  $("keys").innerHTML = st.keys.map(([k, v]) => `<tr><td>${esc(k)}</td><td>${esc(v)}</td></tr>`).join("");
  $("depth-slider").max = st.settings.slider_positions;
}

async function loadImage(index) {  // counts as busy until the new image is drawn
  S.busy += 1;
  try {
    const im = await api("GET", `/api/images/${index}`);
    const changed = !S.image || S.image.index !== im.index;
    if (changed) {
      await new Promise((ok) => { S.img.onload = ok; S.img.onerror = ok; S.img.src = im.url; });
      const maxW = Math.max(400, window.innerWidth - 660), maxH = Math.max(300, window.innerHeight - 70);
      S.scale = Math.min(maxW / im.width, maxH / im.height, 2);
      canvas.width = Math.round(im.width * S.scale); canvas.height = Math.round(im.height * S.scale);
    }
    S.index = im.index; S.image = im; S.items = im.items; S.revision = im.revision; S.preview = null;
    if (!S.items.some((o) => o.id === S.selected)) S.selected = S.items.length ? S.items[0].id : null;
    $("image-name").textContent = `${im.name} (${im.index + 1}/${S.images.length}, K from ${im.K_source})`;
    render();
  } finally { S.busy -= 1; }
}

function item(id) { return S.items.find((o) => o.id === id); }

function replaceItem(next, revision) {
  S.revision = revision;
  const k = S.items.findIndex((o) => o.id === next.id);
  if (k >= 0) S.items[k] = next; else S.items.push(next);
}

async function edit(op, value) {
  const o = item(S.selected);
  if (!o) return;
  const r = await api("POST", `/api/images/${S.index}/objects/${o.id}`, { revision: S.revision, op, value });
  S.preview = null;
  if (r.item) replaceItem(r.item, r.revision);
  else { S.revision = r.revision; S.items = S.items.filter((x) => x.id !== o.id); S.selected = S.items.length ? S.items[0].id : null; }
  say(`${op} saved (revision ${S.revision})`);
  render();
}

async function addBox(bbox) {
  const r = await api("POST", `/api/images/${S.index}/objects`, { revision: S.revision, bbox2D: bbox, label: null });
  replaceItem(r.item, r.revision);
  S.selected = r.item.id;
  say(`new box #${r.item.id} at ${r.item.depth.toFixed(2)} m (${r.item.depth_source})`);
  render();
}

async function undoRedo(which) {
  const r = await api("POST", `/api/${which}`, { revision: S.revision });
  S.revision = r.revision;
  await loadImage(r.image);
  say(`${which} (revision ${S.revision})`);
}

// The slider while it moves: ask for previews, one in flight at a time, always the latest position.
let previewWanted = null, previewRunning = false;
async function previewDepth(depth) {
  previewWanted = depth;
  if (previewRunning) return;
  previewRunning = true;
  try {
    while (previewWanted !== null) {
      const z = previewWanted; previewWanted = null;
      const o = item(S.selected);
      if (!o) break;
      const p = await api("POST", `/api/images/${S.index}/preview`, { id: o.id, depth: z });
      if (S.selected === p.id) { S.preview = p; render(); }
    }
  } finally { previewRunning = false; }
}

// ------------------------------------------------------------------------------------------------ drawing

function project(p) {
  const K = S.image.K, z = p[2];
  return [(K[0][0] * p[0] + K[0][1] * p[1] + K[0][2] * z) / z * S.scale,
          (K[1][1] * p[1] + K[1][2] * z) / z * S.scale];
}

function clipEdge(a, b) {  // the part of segment a-b in front of z = NEAR, or null
  if (a[2] < NEAR && b[2] < NEAR) return null;
  const cut = (p, q) => { const t = (NEAR - p[2]) / (q[2] - p[2]); return p.map((v, i) => v + t * (q[i] - v)); };
  return [a[2] < NEAR ? cut(a, b) : a, b[2] < NEAR ? cut(b, a) : b];
}

function shown(o) { return S.preview && S.preview.id === o.id ? S.preview : o; }

function drawCuboid(o, selected) {
  const box = shown(o), c = box.bbox3D_cam, color = COLORS[o.status];
  ctx.lineWidth = selected ? 2.5 : 1.5; ctx.strokeStyle = color;
  const segments = [];
  for (const [i, j] of EDGES) {
    const e = clipEdge(c[i], c[j]);
    if (!e) continue;
    const a = project(e[0]), b = project(e[1]);
    segments.push([a, b]);
    ctx.beginPath(); ctx.moveTo(a[0], a[1]); ctx.lineTo(b[0], b[1]); ctx.stroke();
  }
  if (FRONT.every((k) => c[k][2] > NEAR)) {
    ctx.fillStyle = color + (selected ? "88" : "55");
    ctx.beginPath();
    FRONT.forEach((k, n) => { const p = project(c[k]); if (n) ctx.lineTo(p[0], p[1]); else ctx.moveTo(p[0], p[1]); });
    ctx.closePath(); ctx.fill();
  }
  S.drawn[o.id] = segments;
}

function drawBox2D(o, selected) {
  const [x1, y1, x2, y2] = o.bbox2D.map((v) => v * S.scale);
  ctx.setLineDash([4, 3]); ctx.lineWidth = 1; ctx.strokeStyle = selected ? "#fff" : "#aaa";
  ctx.strokeRect(x1, y1, x2 - x1, y2 - y1); ctx.setLineDash([]);
  ctx.fillStyle = selected ? "#fff" : "#ccc"; ctx.font = "12px sans-serif";
  ctx.fillText(`#${o.id} ${o.label ?? ""}`, x1 + 2, y1 - 3);
  if (selected) {
    ctx.fillStyle = "#fff";
    for (const [x, y] of [[x1, y1], [x2, y1], [x2, y2], [x1, y2]]) ctx.fillRect(x - 3, y - 3, 6, 6);
  }
}

function render() {
  if (!S.image) return;
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  ctx.drawImage(S.img, 0, 0, canvas.width, canvas.height);
  S.drawn = {};
  for (const o of S.items) if (o.id !== S.selected) { drawCuboid(o, false); drawBox2D(o, false); }
  const sel = item(S.selected);
  if (sel) { drawCuboid(sel, true); drawBox2D(sel, true); }
  if (S.mouse && S.mouse.box) {
    const [x1, y1, x2, y2] = S.mouse.box.map((v) => v * S.scale);
    ctx.strokeStyle = "#0ff"; ctx.lineWidth = 1.5; ctx.strokeRect(x1, y1, x2 - x1, y2 - y1);
  }
  drawViews(); renderPanel(); renderList();
}

function fit(points, w, h, pad) {  // a map of 2D points into a w x h canvas, same scale on both axes
  let lo = [Infinity, Infinity], hi = [-Infinity, -Infinity];
  for (const p of points) { lo = [Math.min(lo[0], p[0]), Math.min(lo[1], p[1])]; hi = [Math.max(hi[0], p[0]), Math.max(hi[1], p[1])]; }
  const s = Math.min((w - 2 * pad) / Math.max(hi[0] - lo[0], 1e-6), (h - 2 * pad) / Math.max(hi[1] - lo[1], 1e-6));
  return (p) => [pad + (p[0] - lo[0]) * s, h - pad - (p[1] - lo[1]) * s];
}

function drawViews() {
  const bev = $("bev-canvas"), side = $("side-canvas");
  const b = bev.getContext("2d"), sd = side.getContext("2d");
  b.clearRect(0, 0, bev.width, bev.height); sd.clearRect(0, 0, side.width, side.height);
  const boxes = S.items.map((o) => [o, shown(o).bbox3D_cam]);
  const all = boxes.flatMap(([, c]) => c);
  if (!all.length) return;
  // top-down: x right, z up the canvas; the camera at the origin with its field of view
  const K = S.image.K, W = S.image.width;
  const zmax = Math.max(...all.map((p) => p[2]));
  const rays = [[(-0.5 - K[0][2]) / K[0][0] * zmax, zmax], [(W - 0.5 - K[0][2]) / K[0][0] * zmax, zmax]];
  const m = fit([...all.map((p) => [p[0], p[2]]), [0, 0], ...rays], bev.width, bev.height, 12);
  b.strokeStyle = "#555"; b.beginPath();
  for (const r of rays) { const o = m([0, 0]), q = m(r); b.moveTo(o[0], o[1]); b.lineTo(q[0], q[1]); }
  b.stroke();
  for (const [o, c] of boxes) {
    const sel = o.id === S.selected;
    b.strokeStyle = COLORS[o.status]; b.lineWidth = sel ? 2.5 : 1.2;
    b.beginPath();
    FOOTPRINT.forEach((k, n) => { const p = m([c[k][0], c[k][2]]); if (n) b.lineTo(p[0], p[1]); else b.moveTo(p[0], p[1]); });
    b.closePath(); b.stroke();
    const f = [m([c[2][0], c[2][2]]), m([c[6][0], c[6][2]])];   // the front edge of the footprint
    b.lineWidth = sel ? 4 : 2.5; b.beginPath(); b.moveTo(f[0][0], f[0][1]); b.lineTo(f[1][0], f[1][1]); b.stroke();
  }
  // side: z right, up (-y) up the canvas; a line at the lowest bottom shows boxes that float above it
  const ms = fit([...all.map((p) => [p[2], -p[1]]), [0, 0]], side.width, side.height, 10);
  const floor = Math.max(...all.map((p) => p[1]));
  sd.strokeStyle = "#555"; sd.beginPath();
  const f0 = ms([0, -floor]), f1 = ms([zmax, -floor]); sd.moveTo(f0[0], f0[1]); sd.lineTo(f1[0], f1[1]); sd.stroke();
  for (const [o, c] of boxes) {
    sd.strokeStyle = COLORS[o.status]; sd.lineWidth = o.id === S.selected ? 2 : 1;
    sd.beginPath();
    for (const [i, j] of EDGES) { const p = ms([c[i][2], -c[i][1]]), q = ms([c[j][2], -c[j][1]]); sd.moveTo(p[0], p[1]); sd.lineTo(q[0], q[1]); }
    sd.stroke();
  }
}

function renderPanel() {
  const o = item(S.selected), slider = $("depth-slider");
  $("object-panel").style.opacity = o ? 1 : 0.4;
  if (!o) { $("depth-value").textContent = ""; $("box-readout").textContent = "no object: drag on the image to draw one"; return; }
  const box = shown(o), z = S.preview && S.preview.id === o.id ? S.preview.depth : o.depth;
  if (document.activeElement !== slider || !S.preview) slider.value = sliderPos(z);
  if (document.activeElement !== $("label-input")) $("label-input").value = o.label ?? "";
  $("depth-value").textContent = `${z.toFixed(3)} m (${o.depth_source})`;
  const d = box.dimensions.map((v) => v.toFixed(2)).join(" x ");
  const a = o.adjustment;
  $("box-readout").textContent = `#${o.id} ${o.status}: centre ${box.center_cam.map((v) => v.toFixed(2)).join(", ")} m, ` +
    `w x h x l ${d} m, alternative ${box.alternative + 1}/${box.alternatives} (${box.alternative_source}), ` +
    `turns ${a.turns}, yaw ${a.yaw_deg}°, confidence ${box.confidence.toFixed(2)}, ${o.edits} edits`;
}

function renderList() {
  $("objects").querySelector("tbody").innerHTML = S.items.map((o) =>
    `<tr data-id="${o.id}" class="${o.id === S.selected ? "selected" : ""}"><td>${o.id}</td><td>${esc(o.label ?? "")}</td>` +
    `<td class="${o.status}">${o.status}</td><td>${o.depth.toFixed(2)}</td></tr>`).join("");
}

function esc(s) { return String(s).replace(/[&<>"']/g, (c) => `&#${c.charCodeAt(0)};`); }

function sliderPos(z) {
  const st = S.settings, lo = Math.log(st.depth_min), hi = Math.log(st.depth_max);
  const t = (Math.log(Math.min(Math.max(z, st.depth_min), st.depth_max)) - lo) / (hi - lo);
  return Math.round(t * st.slider_positions);
}

function sliderDepth(pos) {
  const st = S.settings, lo = Math.log(st.depth_min), hi = Math.log(st.depth_max);
  return Math.exp(lo + (hi - lo) * pos / st.slider_positions);
}

// ------------------------------------------------------------------------------------------------ input

function select(step) {
  if (!S.items.length) return;
  const k = S.items.findIndex((o) => o.id === S.selected);
  S.selected = S.items[(k + step + S.items.length) % S.items.length].id;
  S.preview = null; render();
}

async function gotoImage(step) {
  const next = S.index + step;
  if (next < 0 || next >= S.images.length) return;
  S.selected = null; await loadImage(next);
}

function stepDepth(factor) {
  const o = item(S.selected);
  if (!o) return;
  const z = Math.min(Math.max(o.depth * factor, S.settings.depth_min), S.settings.depth_max);
  return edit("depth", Number(z.toFixed(6)));
}

function toImage(ev) {
  const r = canvas.getBoundingClientRect();
  return [(ev.clientX - r.left) / S.scale - 0.5, (ev.clientY - r.top) / S.scale - 0.5];
}

canvas.addEventListener("mousedown", (ev) => {
  if (!S.image) return;
  const [x, y] = toImage(ev), o = item(S.selected), tol = 8 / S.scale;
  if (o) {
    const b = o.bbox2D, corners = [[b[0], b[1]], [b[2], b[1]], [b[2], b[3]], [b[0], b[3]]];
    const k = corners.findIndex(([cx, cy]) => Math.abs(cx - x) < tol && Math.abs(cy - y) < tol);
    if (k >= 0) { S.mouse = { mode: "resize", corner: k, start: [x, y], box: b.slice() }; return; }
  }
  S.mouse = { mode: "draw", start: [x, y], box: null };
});

canvas.addEventListener("mousemove", (ev) => {
  if (!S.mouse) return;
  const [x, y] = toImage(ev), m = S.mouse;
  if (m.mode === "draw") {
    m.box = [Math.min(m.start[0], x), Math.min(m.start[1], y), Math.max(m.start[0], x), Math.max(m.start[1], y)];
  } else {
    const b = m.box, k = m.corner;
    if (k === 0 || k === 3) b[0] = x; else b[2] = x;
    if (k === 0 || k === 1) b[1] = y; else b[3] = y;
  }
  render();
});

window.addEventListener("mouseup", async (ev) => {
  const m = S.mouse;
  if (!m) return;
  S.mouse = null;
  const [x, y] = toImage(ev);
  if (m.mode === "draw" && m.box && m.box[2] - m.box[0] > 4 && m.box[3] - m.box[1] > 4) {
    await addBox(m.box.map((v) => Number(v.toFixed(1))));
  } else if (m.mode === "resize") {
    const b = [Math.min(m.box[0], m.box[2]), Math.min(m.box[1], m.box[3]), Math.max(m.box[0], m.box[2]), Math.max(m.box[1], m.box[3])];
    await edit("bbox", b.map((v) => Number(v.toFixed(1))));
  } else {  // a click: select the smallest box under it
    const hits = S.items.filter((o) => x >= o.bbox2D[0] && x <= o.bbox2D[2] && y >= o.bbox2D[1] && y <= o.bbox2D[3]);
    hits.sort((a, b) => (a.bbox2D[2] - a.bbox2D[0]) * (a.bbox2D[3] - a.bbox2D[1]) - (b.bbox2D[2] - b.bbox2D[0]) * (b.bbox2D[3] - b.bbox2D[1]));
    if (hits.length) { S.selected = hits[0].id; S.preview = null; }
    render();
  }
});

$("depth-slider").addEventListener("input", (ev) => previewDepth(sliderDepth(Number(ev.target.value))));
$("depth-slider").addEventListener("change", (ev) => edit("depth", Number(sliderDepth(Number(ev.target.value)).toFixed(6))));
$("label-input").addEventListener("change", (ev) => edit("label", ev.target.value));
$("objects").addEventListener("click", (ev) => {
  const tr = ev.target.closest("tr[data-id]");
  if (tr) { S.selected = Number(tr.dataset.id); S.preview = null; render(); }
});
for (const button of document.querySelectorAll("button[data-op]")) {
  button.addEventListener("click", () => {
    const { op, value, axis } = button.dataset;
    const v = op === "status" ? value : value === undefined ? null : Number(value);
    edit(op, axis ? { axis, steps: v } : v).catch(() => {});
  });
}
$("prev-image").onclick = () => gotoImage(-1);
$("next-image").onclick = () => gotoImage(1);
$("undo").onclick = () => undoRedo("undo");
$("redo").onclick = () => undoRedo("redo");
$("export").onclick = async () => { const r = await api("POST", "/api/export"); say(`exported ${r.annotations} objects to ${r.file}`); };

const KEYMAP = {
  n: () => select(1), p: () => select(-1), PageDown: () => gotoImage(1), PageUp: () => gotoImage(-1),
  a: () => edit("status", "accepted"), r: () => edit("status", "rejected"), u: () => edit("status", "pending"),
  t: () => edit("turn", 1), T: () => edit("turn", -1), q: () => edit("yaw", -1), e: () => edit("yaw", 1),
  c: () => edit("alt", 1), C: () => edit("alt", -1), 0: () => edit("reset", null), Delete: () => edit("delete", null),
  w: () => edit("dim", { axis: "w", steps: 1 }), W: () => edit("dim", { axis: "w", steps: -1 }),
  h: () => edit("dim", { axis: "h", steps: 1 }), H: () => edit("dim", { axis: "h", steps: -1 }),
  l: () => edit("dim", { axis: "l", steps: 1 }), L: () => edit("dim", { axis: "l", steps: -1 }),
  x: () => $("export").click(),
};

window.addEventListener("keydown", (ev) => {
  if (ev.target === $("label-input")) { if (ev.key === "Enter" || ev.key === "Escape") ev.target.blur(); return; }
  if (ev.ctrlKey || ev.metaKey) {
    if (ev.key === "z") { ev.preventDefault(); undoRedo("undo").catch(() => {}); }
    else if (ev.key === "y") { ev.preventDefault(); undoRedo("redo").catch(() => {}); }
    return;
  }
  const steps = S.settings;
  if (ev.key === "ArrowUp" || ev.key === "ArrowRight") { ev.preventDefault(); stepDepth(ev.shiftKey ? steps.depth_coarse_step : steps.depth_step)?.catch(() => {}); return; }
  if (ev.key === "ArrowDown" || ev.key === "ArrowLeft") { ev.preventDefault(); stepDepth(1 / (ev.shiftKey ? steps.depth_coarse_step : steps.depth_step))?.catch(() => {}); return; }
  const f = KEYMAP[ev.key];
  if (f) { ev.preventDefault(); Promise.resolve(f()).catch(() => {}); }
});

(async () => { await loadState(); await loadImage(0); say(`ready (revision ${S.revision})`); })();
