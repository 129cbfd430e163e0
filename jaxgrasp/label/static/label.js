// The labelling page: one frame at a time on a canvas, its grasps and the model's proposals, every change saved
// at once (PUT /api/frames/NAME with the version it was made on). Grasps are {x, y, angle, width, length,
// object_id} in image pixels, angle in radians in GG-CNN's convention (closing direction (cos a, -sin a), image
// y down), exactly what the server writes as Cornell rectangles.
"use strict";

const $ = (id) => document.getElementById(id);
const SAME = 1e-6;
const S = {
  frames: [], index: -1, frame: null, labels: null, view: "colour", image: null,
  zoom: 1, ox: 0, oy: 0, sel: null, undo: [], redo: [], objectId: 0,
  saving: false, dirty: false, conflict: false, drag: null, space: false,
};

// ----------------------------------------------------------------------------------------------- geometry
function cornersOf(g) {
  const c = Math.cos(g.angle), s = Math.sin(g.angle);
  const dx = g.width / 2 * c, dy = -g.width / 2 * s, nx = g.length / 2 * s, ny = g.length / 2 * c;
  return [[g.x - dx - nx, g.y - dy - ny], [g.x + dx - nx, g.y + dy - ny],
          [g.x + dx + nx, g.y + dy + ny], [g.x - dx + nx, g.y - dy + ny]];
}
function wrap(a) { return ((a + Math.PI / 2) % Math.PI + Math.PI) % Math.PI - Math.PI / 2; }
function inside(p, poly) {
  let hit = false;
  for (let i = 0, j = poly.length - 1; i < poly.length; j = i++) {
    const [xi, yi] = poly[i], [xj, yj] = poly[j];
    if ((yi > p[1]) !== (yj > p[1]) && p[0] < (xj - xi) * (p[1] - yi) / (yj - yi) + xi) hit = !hit;
  }
  return hit;
}
function same(a, b) {
  const ca = cornersOf(a), cb = cornersOf(b);
  return ca.every((p, k) => Math.abs(p[0] - cb[k][0]) < SAME && Math.abs(p[1] - cb[k][1]) < SAME);
}
function plain(g, withId) {
  const out = {x: g.x, y: g.y, angle: g.angle, width: g.width, length: g.length};
  if (withId) out.object_id = g.object_id ?? 0;
  return out;
}
function toImage(e) {
  const r = $("canvas").getBoundingClientRect();
  return [(e.clientX - r.left - S.ox) / S.zoom, (e.clientY - r.top - S.oy) / S.zoom];
}
function proposalStatus(p) {
  if (S.labels.grasps.some((g) => same(g, p))) return "accepted";
  if (S.labels.negatives.some((g) => same(g, p))) return "rejected";
  return "pending";
}
function pending() { return S.frame.proposals.filter((p) => proposalStatus(p) === "pending"); }

// ----------------------------------------------------------------------------------------------- server
async function api(method, url, body) {
  const init = {method, headers: {}};
  if (body !== undefined) { init.headers["Content-Type"] = "application/json"; init.body = JSON.stringify(body); }
  const response = await fetch(url, init);
  const data = await response.json().catch(() => ({error: `${response.status} ${response.statusText}`}));
  return {ok: response.ok, status: response.status, data};
}
function frameUrl(name) { return "/api/frames/" + name.split("/").map(encodeURIComponent).join("/"); }
function banner(text, kind) {
  $("banner").hidden = !text;
  $("banner").className = kind || "";
  $("banner-text").textContent = text || "";
  $("banner-reload").hidden = kind === "info";
}

async function loadList() {
  const r = await api("GET", "/api/frames");
  S.frames = r.data.frames;
  $("folder").textContent = r.data.folder;
  $("model").textContent = r.data.model ? "proposals: " + r.data.model : "no model";
  renderList(r.data.counts);
}
async function loadFrame(index) {
  if (index < 0 || index >= S.frames.length) return;
  const r = await api("GET", frameUrl(S.frames[index].name));
  if (!r.ok) { banner(r.data.error); return; }
  S.index = index; S.frame = r.data; S.labels = labelsOf(r.data); S.undo = []; S.redo = []; S.sel = null;
  S.conflict = false; S.dirty = false; banner("");
  if (!S.frame.views.includes(S.view)) S.view = S.frame.views[0] || "colour";
  await loadImage(true);
  render();
}
function labelsOf(d) {
  return {grasps: d.grasps.map((g) => plain(g, true)), negatives: d.negatives.map((g) => plain(g, false)),
          skipped: d.state === "skipped"};
}
function loadImage(fit) {
  return new Promise((resolve) => {
    const img = new Image();
    img.onload = () => { S.image = img; if (fit) fitView(); render(); resolve(); };
    img.onerror = () => { S.image = null; banner(`frame ${S.frame.name}: no ${S.view} image`); render(); resolve(); };
    img.src = `/api/image/${S.view}/` + S.frame.name.split("/").map(encodeURIComponent).join("/");
  });
}

function change(mutate) {
  if (S.conflict) { banner("This frame was saved elsewhere: reload it before changing it."); return; }
  S.undo.push(JSON.stringify(S.labels)); S.redo = [];
  mutate(S.labels);
  render(); save();
}
function restore(from, to) {
  if (!from.length || S.conflict) return;
  to.push(JSON.stringify(S.labels));
  S.labels = JSON.parse(from.pop()); S.sel = null;
  render(); save();
}
async function save() {
  if (S.saving) { S.dirty = true; return; }
  S.saving = true; S.dirty = false;
  $("save-state").textContent = "saving...";
  const name = S.frame.name;
  const body = {version: S.frame.version, skipped: S.labels.skipped,
                grasps: S.labels.grasps.map((g) => plain(g, true)),
                negatives: S.labels.negatives.map((g) => plain(g, false))};
  const r = await api("PUT", frameUrl(name), body);
  S.saving = false;
  if (S.frame.name !== name) return;
  if (r.ok) {
    S.frame = r.data;
    if (!S.dirty) S.labels = labelsOf(r.data);  // what is on disk, exactly
    const entry = S.frames[S.index];
    entry.state = r.data.state; entry.grasps = r.data.grasps.length; entry.version = r.data.version;
    renderList();
    if (S.dirty) { save(); return; }
    $("save-state").textContent = `saved (version ${r.data.version})`;
    document.body.dataset.saved = `${name}@${r.data.version}`;
    banner("");
  } else {
    if (r.status === 409) S.conflict = true;
    else { S.labels = labelsOf(S.frame); S.undo.pop(); S.sel = null; }  // back to what is on disk
    banner(r.data.error || `save failed (${r.status})`);
    $("save-state").textContent = "not saved";
    document.body.dataset.saved = `${name}@error`;
  }
  render();
}

// ----------------------------------------------------------------------------------------------- actions
function selected() {
  if (!S.sel) return null;
  return S.sel.kind === "grasp" ? S.labels.grasps[S.sel.i] : S.frame.proposals[S.sel.i];
}
function targetProposal() {
  if (S.sel && S.sel.kind === "proposal" && proposalStatus(S.frame.proposals[S.sel.i]) === "pending") {
    return S.frame.proposals[S.sel.i];
  }
  return pending()[0] || null;
}
function accept(p) {
  if (!p) return;
  change((l) => l.grasps.push(Object.assign(plain(p, false), {object_id: S.objectId})));
  S.sel = {kind: "grasp", i: S.labels.grasps.length - 1};
  render();
}
function reject(p) {
  if (!p) return;
  change((l) => l.negatives.push(plain(p, false)));
  S.sel = null;
}
function editGrasp(f) {
  if (!S.sel || S.sel.kind !== "grasp") return;
  const i = S.sel.i;
  change((l) => f(l.grasps[i]));
}
function cycle(step) {
  const items = S.labels.grasps.map((_, i) => ({kind: "grasp", i}))
    .concat(S.frame.proposals.map((p, i) => ({kind: "proposal", i})).filter((s) =>
      proposalStatus(S.frame.proposals[s.i]) === "pending"));
  if (!items.length) return;
  const k = S.sel ? items.findIndex((s) => s.kind === S.sel.kind && s.i === S.sel.i) : -1;
  S.sel = items[(k + step + items.length) % items.length];
  render();
}

document.addEventListener("keydown", (e) => {
  if (!S.frame) return;
  const k = e.key, fine = e.shiftKey, ctrl = e.ctrlKey || e.metaKey;
  const deg = Math.PI / 180;
  let done = true;
  if (ctrl && (k === "z" || k === "Z")) { if (e.shiftKey) restore(S.redo, S.undo); else restore(S.undo, S.redo); }
  else if (ctrl && (k === "y" || k === "Y")) restore(S.redo, S.undo);
  else if (ctrl) done = false;
  else if (k === " ") S.space = true;
  else if (k === "a") accept(targetProposal());
  else if (k === "A") { const all = pending(); if (all.length) change((l) => all.forEach((p) =>
    l.grasps.push(Object.assign(plain(p, false), {object_id: S.objectId})))); }
  else if (k === "x" || k === "X") reject(targetProposal());
  else if (k === "q" || k === "Q") editGrasp((g) => { g.angle = wrap(g.angle - (fine ? 1 : 5) * deg); });
  else if (k === "e" || k === "E") editGrasp((g) => { g.angle = wrap(g.angle + (fine ? 1 : 5) * deg); });
  else if (k === "w" || k === "W") editGrasp((g) => { g.length *= fine ? 1.02 : 1.1; });
  else if (k === "s" || k === "S") editGrasp((g) => { g.length = Math.max(1, g.length / (fine ? 1.02 : 1.1)); });
  else if (k === "]" || k === "}") editGrasp((g) => { g.width *= fine ? 1.02 : 1.1; });
  else if (k === "[" || k === "{") editGrasp((g) => { g.width = Math.max(1, g.width / (fine ? 1.02 : 1.1)); });
  else if (k.startsWith("Arrow")) {
    const d = fine ? 10 : 1;
    const [dx, dy] = {ArrowLeft: [-d, 0], ArrowRight: [d, 0], ArrowUp: [0, -d], ArrowDown: [0, d]}[k];
    editGrasp((g) => { g.x += dx; g.y += dy; });
  }
  else if (/^[0-9]$/.test(k)) {
    S.objectId = Number(k);
    if (S.sel && S.sel.kind === "grasp") editGrasp((g) => { g.object_id = S.objectId; }); else render();
  }
  else if (k === "Delete" || k === "Backspace") {
    if (S.sel && S.sel.kind === "grasp") { const i = S.sel.i; S.sel = null; change((l) => l.grasps.splice(i, 1)); }
  }
  else if (k === "Tab") cycle(e.shiftKey ? -1 : 1);
  else if (k === "Escape") { S.sel = null; render(); }
  else if (k === "n" || k === "PageDown") loadFrame(S.index + 1);
  else if (k === "p" || k === "PageUp") loadFrame(S.index - 1);
  else if (k === "k") toggleSkip();
  else if (k === "v") toggleView();
  else if (k === "f") { fitView(); render(); }
  else done = false;
  if (done) e.preventDefault();
});
document.addEventListener("keyup", (e) => { if (e.key === " ") S.space = false; });

function toggleSkip() {
  if (!S.labels.skipped && S.labels.grasps.length) {
    banner(`a skipped frame has no grasps: delete its ${S.labels.grasps.length} grasps first`); return;
  }
  change((l) => { l.skipped = !l.skipped; });
}
function toggleView() {
  const other = S.view === "colour" ? "depth" : "colour";
  if (!S.frame.views.includes(other)) { banner(`this frame has no ${other} image`); return; }
  S.view = other; loadImage(false);
}

// ----------------------------------------------------------------------------------------------- mouse
const canvas = $("canvas");
canvas.addEventListener("contextmenu", (e) => e.preventDefault());
canvas.addEventListener("mousedown", (e) => {
  if (!S.frame) return;
  canvas.focus();
  if (e.button !== 0 || S.space) {
    S.drag = {kind: "pan", sx: e.clientX, sy: e.clientY, ox: S.ox, oy: S.oy}; return;
  }
  const p = toImage(e);
  const order = S.labels.grasps.map((g, i) => i).reverse();
  if (S.sel && S.sel.kind === "grasp") order.unshift(S.sel.i);
  const hit = order.find((i) => inside(p, cornersOf(S.labels.grasps[i])));
  if (hit !== undefined) {
    S.sel = {kind: "grasp", i: hit};
    S.drag = {kind: "move", start: p, before: JSON.stringify(S.labels), x: S.labels.grasps[hit].x,
              y: S.labels.grasps[hit].y, moved: false};
  } else {
    const prop = S.frame.proposals.findIndex((q) => proposalStatus(q) === "pending" && inside(p, cornersOf(q)));
    if (prop >= 0) { S.sel = {kind: "proposal", i: prop}; S.drag = null; }
    else S.drag = {kind: "draw", a: p, b: p, sx: e.clientX, sy: e.clientY};
  }
  render();
});
window.addEventListener("mousemove", (e) => {
  const d = S.drag;
  if (!d) return;
  if (d.kind === "pan") { S.ox = d.ox + e.clientX - d.sx; S.oy = d.oy + e.clientY - d.sy; }
  else if (d.kind === "draw") d.b = toImage(e);
  else if (d.kind === "move" && !S.conflict) {
    const p = toImage(e), g = S.labels.grasps[S.sel.i];
    g.x = d.x + p[0] - d.start[0]; g.y = d.y + p[1] - d.start[1]; d.moved = true;
  }
  render();
});
window.addEventListener("mouseup", (e) => {
  const d = S.drag;
  S.drag = null;
  if (!d) return;
  if (d.kind === "draw") {
    if (Math.hypot(e.clientX - d.sx, e.clientY - d.sy) < 5) { S.sel = null; render(); return; }
    const [a, b] = [d.a, toImage(e)];
    const width = Math.hypot(b[0] - a[0], b[1] - a[1]);
    const g = {x: (a[0] + b[0]) / 2, y: (a[1] + b[1]) / 2, angle: wrap(Math.atan2(-(b[1] - a[1]), b[0] - a[0])),
               width, length: width / 2, object_id: S.objectId};
    change((l) => l.grasps.push(g));
    S.sel = {kind: "grasp", i: S.labels.grasps.length - 1};
    render();
  } else if (d.kind === "move" && d.moved) {
    S.undo.push(d.before); S.redo = []; save();
  }
});
canvas.addEventListener("wheel", (e) => {
  e.preventDefault();
  const r = canvas.getBoundingClientRect(), mx = e.clientX - r.left, my = e.clientY - r.top;
  const f = Math.exp(-e.deltaY * 0.0015), zoom = Math.min(40, Math.max(0.05, S.zoom * f));
  S.ox = mx - (mx - S.ox) * zoom / S.zoom; S.oy = my - (my - S.oy) * zoom / S.zoom; S.zoom = zoom;
  render();
}, {passive: false});

// ----------------------------------------------------------------------------------------------- drawing
function fitView() {
  if (!S.frame) return;
  const r = canvas.getBoundingClientRect();
  S.zoom = Math.min(r.width / S.frame.width, r.height / S.frame.height) * 0.98;
  S.ox = (r.width - S.frame.width * S.zoom) / 2; S.oy = (r.height - S.frame.height * S.zoom) / 2;
}
function outline(ctx, g, colours, lineWidth, dash) {
  const c = cornersOf(g).map(([x, y]) => [x * S.zoom + S.ox, y * S.zoom + S.oy]);
  ctx.setLineDash(dash || []);
  ctx.lineWidth = lineWidth;
  [[0, 1, colours[0]], [1, 2, colours[1]], [2, 3, colours[0]], [3, 0, colours[1]]].forEach(([a, b, colour]) => {
    ctx.strokeStyle = colour; ctx.beginPath(); ctx.moveTo(...c[a]); ctx.lineTo(...c[b]); ctx.stroke();
  });
  ctx.setLineDash([]);
  return [g.x * S.zoom + S.ox, g.y * S.zoom + S.oy];
}
function render() {
  const dpr = window.devicePixelRatio || 1, r = canvas.getBoundingClientRect();
  if (canvas.width !== Math.round(r.width * dpr) || canvas.height !== Math.round(r.height * dpr)) {
    canvas.width = Math.round(r.width * dpr); canvas.height = Math.round(r.height * dpr);
  }
  const ctx = canvas.getContext("2d");
  ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  ctx.clearRect(0, 0, r.width, r.height);
  if (!S.frame) return;
  if (S.image) {
    ctx.imageSmoothingEnabled = S.zoom < 2;
    ctx.drawImage(S.image, S.ox, S.oy, S.frame.width * S.zoom, S.frame.height * S.zoom);
  }
  ctx.font = "12px monospace";
  S.labels.negatives.forEach((g) => outline(ctx, g, ["#9e9e9e", "#9e9e9e"], 1, [3, 3]));
  S.frame.proposals.forEach((p, i) => {
    if (proposalStatus(p) !== "pending") return;
    const sel = S.sel && S.sel.kind === "proposal" && S.sel.i === i;
    const [x, y] = outline(ctx, p, ["#ffeb3b", "#ffeb3b"], sel ? 3 : 1.5, [6, 4]);
    ctx.fillStyle = "#ffeb3b"; ctx.fillText(`${(p.quality ?? 0).toFixed(2)}`, x + 4, y - 4);
  });
  S.labels.grasps.forEach((g, i) => {
    const sel = S.sel && S.sel.kind === "grasp" && S.sel.i === i;
    if (sel) outline(ctx, g, ["white", "white"], 5);
    const [x, y] = outline(ctx, g, ["#ff2828", "#28c8ff"], sel ? 3 : 2);
    ctx.fillStyle = "white"; ctx.fillText(String(g.object_id ?? 0), x - 3, y + 4);
  });
  const d = S.drag;
  if (d && d.kind === "draw") {
    ctx.strokeStyle = "#ff2828"; ctx.lineWidth = 2; ctx.beginPath();
    ctx.moveTo(d.a[0] * S.zoom + S.ox, d.a[1] * S.zoom + S.oy);
    ctx.lineTo(d.b[0] * S.zoom + S.ox, d.b[1] * S.zoom + S.oy); ctx.stroke();
  }
  renderPanel();
}
function renderList(counts) {
  const ol = $("frames");
  ol.replaceChildren(...S.frames.map((f, i) => {
    const li = document.createElement("li");
    li.className = i === S.index ? "current" : "";
    li.dataset.name = f.name;
    const name = document.createElement("span"); name.textContent = f.name;
    const state = document.createElement("span"); state.className = "state " + f.state.replace(" ", "-");
    state.classList.toggle("labelled", f.state === "labelled");
    state.textContent = f.state === "labelled" ? `${f.grasps}` : f.state;
    state.title = f.error || f.state;
    li.append(name, state);
    li.onclick = () => loadFrame(i);
    return li;
  }));
  const c = counts || {};
  if (!counts) S.frames.forEach((f) => { c[f.state] = (c[f.state] || 0) + 1; });
  $("counts").textContent = `${S.frames.length} frames: ${c["labelled"] || 0} labelled, ` +
    `${c["skipped"] || 0} skipped, ${c["not labelled"] || 0} not labelled`;
}
function renderPanel() {
  const f = S.frame;
  $("frame-name").textContent = `${f.name} (${f.width}x${f.height})`;
  const state = S.labels.skipped ? "skipped" : (S.labels.grasps.length ? "labelled" : "not labelled");
  $("frame-state").textContent = state;
  $("frame-state").className = "state " + (state === "not labelled" ? "" : state);
  $("view").textContent = "view: " + S.view;
  $("skip").textContent = S.labels.skipped ? "un-skip frame" : "skip frame";
  $("object-id").textContent = String(S.objectId);
  $("proposals-note").textContent = f.proposals_note || "";
  const deg = (a) => (a * 180 / Math.PI).toFixed(0);
  $("proposals").replaceChildren(...f.proposals.map((p, i) => {
    const li = document.createElement("li"), status = proposalStatus(p);
    li.className = status + (S.sel && S.sel.kind === "proposal" && S.sel.i === i ? " selected" : "");
    li.textContent = `q ${(p.quality ?? 0).toFixed(2)} (${p.x.toFixed(0)}, ${p.y.toFixed(0)}) ${deg(p.angle)}° ` +
      `w ${p.width.toFixed(0)} ${status}`;
    li.onclick = () => { if (status === "pending") { S.sel = {kind: "proposal", i}; render(); } };
    return li;
  }));
  $("grasps").replaceChildren(...S.labels.grasps.map((g, i) => {
    const li = document.createElement("li");
    li.className = S.sel && S.sel.kind === "grasp" && S.sel.i === i ? "selected" : "";
    li.textContent = `id ${g.object_id} (${g.x.toFixed(0)}, ${g.y.toFixed(0)}) ${deg(g.angle)}° ` +
      `w ${g.width.toFixed(0)} jaw ${g.length.toFixed(0)}`;
    li.onclick = () => { S.sel = {kind: "grasp", i}; render(); };
    return li;
  }));
}

$("prev").onclick = () => loadFrame(S.index - 1);
$("next").onclick = () => loadFrame(S.index + 1);
$("view").onclick = toggleView;
$("fit").onclick = () => { fitView(); render(); };
$("skip").onclick = toggleSkip;
$("undo").onclick = () => restore(S.undo, S.redo);
$("redo").onclick = () => restore(S.redo, S.undo);
$("accept").onclick = () => accept(targetProposal());
$("reject").onclick = () => reject(targetProposal());
$("banner-reload").onclick = () => loadFrame(S.index);
window.addEventListener("resize", () => { fitView(); render(); });
// For tests and scripts: where image pixel (x, y) is on the canvas, in CSS pixels from its top-left corner.
window.jaxgraspLabel = {toCanvas: (x, y) => [x * S.zoom + S.ox, y * S.zoom + S.oy], state: S};

loadList().then(() => {
  const first = S.frames.findIndex((f) => f.state === "not labelled");
  return loadFrame(first >= 0 ? first : 0);
});
