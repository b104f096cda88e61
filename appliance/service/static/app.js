// Live dashboard: panorama snapshots, tracks from the /ws/tracks WebSocket drawn on a canvas,
// a top-down view of bearings, a floor view in metres, zones and tripwires, the track list,
// place events and /stats. Reconnects when the socket drops.
// The boxes drawn on the panorama are those of the frame the picture shows: each snapshot says its
// update number (X-Seq), the page keeps the last seconds of messages and draws the matching one.
"use strict";

const token = new URLSearchParams(location.search).get("token");
const withToken = (path) => token ? `${path}${path.includes("?") ? "&" : "?"}token=${encodeURIComponent(token)}` : path;
const $ = (id) => document.getElementById(id);

const state = { tracks: [], size: [1280, 720], frame: -1, connected: false, msg: null };
// The messages of the last few seconds by seq, and what the panorama shows now.
const recent = new Map();
const RECENT_MAX = 150;
const shown = { seq: null, frame: null, msg: null, url: null };
// Zones and tripwires (GET /zones, polled) and the lens height (GET /config, once): 0 means no floor positions.
const places = { zones: [], tripwires: [], heightM: null };

// Same hue per ID as the server's drawings.
function colorFor(id) { return `hsl(${(id * 47 * 2) % 360}, 85%, 55%)`; }
// A zone's hue from its name, so it keeps its colour across reloads and config edits.
function zoneHue(name) { let h = 0; for (let i = 0; i < name.length; i++) h = (h * 31 + name.charCodeAt(i)) % 360; return h; }

// -- angles: yaw grows to the right (clockwise seen from above), degrees ------------------------------
const wrapDeg = (a) => ((((a + 180) % 360) + 360) % 360) - 180;
// the clockwise width of [from, to], in (0, 360] (equal ends: all round), as the server counts it
function spanDeg(from, to) { const s = (((to - from) % 360) + 360) % 360; return s === 0 ? 360 : s; }
const heading = (msg) => (msg && msg.camera && Number.isFinite(msg.camera.yaw) ? msg.camera.yaw : 0);
// A world-frame bearing seen by the camera now: the camera's heading taken off.
const toCamera = (yaw, frame, head) => (frame === "world" ? yaw - head : yaw);

// -- panorama: a fresh snapshot as soon as the previous one has loaded ----------------------------
// fetched (not an <img> URL) so that its X-Seq header is read: the overlay is that frame's message
async function refreshPanorama() {
  try {
    const r = await fetch(withToken("/snapshot.jpg?raw=1"), { cache: "no-store" });
    if (!r.ok) throw new Error(`snapshot ${r.status}`);
    const seq = Number(r.headers.get("X-Seq")), frame = Number(r.headers.get("X-Frame"));
    const url = URL.createObjectURL(await r.blob());
    const next = new Image();
    await new Promise((resolve, reject) => { next.onload = resolve; next.onerror = reject; next.src = url; });
    const img = $("panorama");
    img.src = url;
    img.dataset.seq = String(seq); img.dataset.frame = String(frame);
    if (shown.url) URL.revokeObjectURL(shown.url);
    Object.assign(shown, { seq, frame, url, msg: matching(seq) });
    drawOverlay();
    setTimeout(refreshPanorama, 200);
  } catch (e) {
    setTimeout(refreshPanorama, 1000);
  }
}

// The message of update ``seq``; one not received (yet, or dropped for a slow page) is the nearest by seq.
function matching(seq) {
  if (recent.has(seq)) return recent.get(seq);
  let best = null;
  for (const [s, m] of recent) if (best === null || Math.abs(s - seq) < Math.abs(best.seq - seq)) best = m;
  return best;
}

function remember(msg) {
  recent.set(msg.seq, msg);
  while (recent.size > RECENT_MAX) recent.delete(recent.keys().next().value);
  // the picture came before its message: draw the boxes once it is here
  if (shown.seq === msg.seq && shown.msg !== msg) { shown.msg = msg; drawOverlay(); }
}

// -- shared drawing helpers ---------------------------------------------------------------------
// One hatch pattern per canvas, made once: masked sectors are drawn hatched so the picture under them still shows.
const HATCH = (() => {
  const c = document.createElement("canvas"); c.width = c.height = 8;
  const x = c.getContext("2d");
  x.strokeStyle = "rgba(255, 255, 255, 0.55)"; x.lineWidth = 2;
  x.beginPath(); x.moveTo(-2, 10); x.lineTo(10, -2); x.moveTo(-2, 2); x.lineTo(2, -2); x.moveTo(6, 10); x.lineTo(10, 6); x.stroke();
  return c;
})();
const hatches = new Map();
function hatchFor(ctx) {
  let p = hatches.get(ctx);
  if (!p) { p = ctx.createPattern(HATCH, "repeat"); hatches.set(ctx, p); }
  return p;
}

// The privacy sectors of a message: absent or null where none are configured.
const privacyOf = (msg) => (msg && Array.isArray(msg.privacy) ? msg.privacy : []);

// A canvas sized to its box once (not on every draw: a new backing store each frame is what we avoid).
function fitCanvas(canvas) {
  const rect = canvas.getBoundingClientRect();
  const w = Math.max(1, Math.round(rect.width)), h = Math.max(1, Math.round(rect.height));
  if (canvas.width !== w || canvas.height !== h) { canvas.width = w; canvas.height = h; }
}

// A wedge of bearings [from, to] (camera frame, clockwise) around (cx, cy) out to radius r.
function wedge(ctx, cx, cy, r, from, to) {
  const a0 = ((from - 90) * Math.PI) / 180, a1 = a0 + (spanDeg(from, to) * Math.PI) / 180;
  ctx.beginPath(); ctx.moveTo(cx, cy); ctx.arc(cx, cy, r, a0, a1, false); ctx.closePath();
}

// The privacy sectors and sector zones around a centre: shared by the bearings plot and the floor view.
function drawWedges(ctx, cx, cy, r, msg) {
  const head = heading(msg);
  for (const z of places.zones) {
    if (z.kind !== "sector" || !z.yaw_deg) continue;
    const hue = zoneHue(z.name);
    wedge(ctx, cx, cy, r, toCamera(z.yaw_deg[0], z.frame, head), toCamera(z.yaw_deg[1], z.frame, head));
    ctx.fillStyle = `hsla(${hue}, 70%, 55%, ${z.count > 0 ? 0.28 : 0.14})`; ctx.fill();
    ctx.strokeStyle = `hsla(${hue}, 70%, 60%, 0.8)`; ctx.lineWidth = 1; ctx.stroke();
  }
  for (const p of privacyOf(msg)) {
    if (p.whole) { ctx.beginPath(); ctx.arc(cx, cy, r, 0, 2 * Math.PI); } else wedge(ctx, cx, cy, r, p.yaw_deg[0], p.yaw_deg[1]);
    ctx.fillStyle = "rgba(0, 0, 0, 0.45)"; ctx.fill();
    ctx.fillStyle = hatchFor(ctx); ctx.fill();
    ctx.setLineDash([4, 3]); ctx.strokeStyle = "#d0d0d0"; ctx.lineWidth = 1; ctx.stroke(); ctx.setLineDash([]);
  }
  ctx.setLineDash([5, 4]);
  for (const w of places.tripwires) {
    if (w.yaw_deg == null) continue;
    const a = (toCamera(w.yaw_deg, w.frame, head) * Math.PI) / 180;
    ctx.strokeStyle = `hsla(${zoneHue(w.name)}, 80%, 65%, 0.9)`; ctx.lineWidth = 1.5;
    ctx.beginPath(); ctx.moveTo(cx, cy); ctx.lineTo(cx + r * Math.sin(a), cy - r * Math.cos(a)); ctx.stroke();
  }
  ctx.setLineDash([]);
}

// -- drawing the panorama's overlay ------------------------------------------------------------------
function drawOverlay() {
  const canvas = $("overlay");
  fitCanvas(canvas);
  const ctx = canvas.getContext("2d");
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  const msg = shown.msg;
  canvas.dataset.seq = msg ? String(msg.seq) : "";
  if (!msg) return;
  drawPlaces(ctx, canvas.width, canvas.height, msg);
  const [W, H] = msg.size || state.size;
  const sx = canvas.width / W, sy = canvas.height / H;
  ctx.lineWidth = 2; ctx.font = "12px system-ui";
  for (const t of msg.tracks) {
    const [x, y, w, h] = t.box;
    ctx.strokeStyle = ctx.fillStyle = colorFor(t.id);
    if (w >= W - 0.5) {
      // Around a pole the box is a hull that spans every yaw: drawn dashed, with the person's centre marked
      // where their yaw and pitch put it.
      ctx.setLineDash([6, 4]);
      ctx.strokeRect(0, y * sy, canvas.width, h * sy);
      ctx.setLineDash([]);
      const cx = ((t.yaw + 180) / 360) * W * sx, cy = ((90 - t.pitch) / 180) * H * sy;
      ctx.beginPath(); ctx.arc(cx, cy, 5, 0, 2 * Math.PI); ctx.fill();
      ctx.fillText(`#${t.id}`, cx + 7, Math.max(12, cy - 3));
      continue;
    }
    // A box across the seam (x + w > W) is drawn on both edges.
    for (const shift of (x + w > W ? [0, -W] : [0])) {
      ctx.strokeRect((x + shift) * sx, y * sy, w * sx, h * sy);
      ctx.fillText(`#${t.id}`, (x + shift) * sx + 2, Math.max(12, y * sy - 3));
    }
  }
}

// A sector of the panorama (camera yaw [from, to] clockwise, pitch [low, high] or null: all) as the pieces of
// canvas it covers: one, or two where it runs across the seam. Calls fn(x, width) for each.
function sectorPieces(W, from, to, fn) {
  const x0 = ((wrapDeg(from) + 180) / 360) * W, w = (spanDeg(from, to) / 360) * W;
  fn(x0, Math.min(w, W - x0));
  if (x0 + w > W) fn(0, x0 + w - W);
}

// Zones, tripwire bearings and masked sectors where the picture's camera saw them (its own heading).
function drawPlaces(ctx, W, H, msg) {
  const head = heading(msg);
  const rowOf = (pitch) => ((90 - pitch) / 180) * H;
  ctx.font = "12px system-ui"; ctx.lineWidth = 1.5;
  for (const z of places.zones) {
    if (z.kind !== "sector" || !z.yaw_deg) continue;
    const hue = zoneHue(z.name), from = toCamera(z.yaw_deg[0], z.frame, head), to = toCamera(z.yaw_deg[1], z.frame, head);
    const y0 = z.pitch_deg ? rowOf(z.pitch_deg[1]) : 0, y1 = z.pitch_deg ? rowOf(z.pitch_deg[0]) : H;
    const label = `${z.name} · ${z.count}`;
    sectorPieces(W, from, to, (x, w) => {
      ctx.fillStyle = `hsla(${hue}, 70%, 55%, ${z.count > 0 ? 0.22 : 0.1})`;
      ctx.fillRect(x, y0, w, y1 - y0);
      if (z.pitch_deg) {
        ctx.strokeStyle = `hsla(${hue}, 70%, 60%, 0.9)`;
        ctx.beginPath(); ctx.moveTo(x, y0); ctx.lineTo(x + w, y0); ctx.moveTo(x, y1); ctx.lineTo(x + w, y1); ctx.stroke();
      }
      if (w > 24) { ctx.fillStyle = `hsl(${hue}, 80%, 75%)`; ctx.fillText(label, x + 4, y0 + 14); }
    });
    // the sector's two sides (not the seam, where a piece is only cut): none for a sector all round
    if (spanDeg(from, to) < 360) {
      ctx.strokeStyle = `hsla(${hue}, 70%, 60%, 0.9)`;
      ctx.beginPath();
      for (const e of [from, to]) { const x = ((wrapDeg(e) + 180) / 360) * W; ctx.moveTo(x, y0); ctx.lineTo(x, y1); }
      ctx.stroke();
    }
  }
  ctx.setLineDash([6, 4]);
  for (const w of places.tripwires) {
    if (w.yaw_deg == null) continue;
    const x = ((wrapDeg(toCamera(w.yaw_deg, w.frame, head)) + 180) / 360) * W, hue = zoneHue(w.name);
    ctx.strokeStyle = ctx.fillStyle = `hsl(${hue}, 80%, 65%)`;
    ctx.beginPath(); ctx.moveTo(x, 0); ctx.lineTo(x, H); ctx.stroke();
    const c = w.crossings || {};
    ctx.fillText(`${w.name} →${c.left_to_right ?? 0} ←${c.right_to_left ?? 0}`, Math.min(x + 4, W - 90), H - 6);
  }
  ctx.setLineDash([]);
  for (const p of privacyOf(msg)) {
    const pieces = [];
    if (p.whole) pieces.push([0, W]); else sectorPieces(W, p.yaw_deg[0], p.yaw_deg[1], (x, w) => pieces.push([x, w]));
    const y0 = rowOf(p.pitch_deg ? p.pitch_deg[1] : 90), y1 = rowOf(p.pitch_deg ? p.pitch_deg[0] : -90);
    for (const [x, w] of pieces) {
      ctx.fillStyle = hatchFor(ctx); ctx.fillRect(x, y0, w, y1 - y0);
      ctx.setLineDash([4, 3]); ctx.strokeStyle = "#e0e0e0"; ctx.strokeRect(x + 0.5, y0 + 0.5, w - 1, y1 - y0 - 1); ctx.setLineDash([]);
      ctx.fillStyle = "#f0f0f0";
      if (w > 60) ctx.fillText(p.whole ? "whole picture masked (heading unsure)" : "masked", x + 4, Math.max(y0 + 28, 28));
    }
  }
}

// -- the bearings around the camera ------------------------------------------------------------------
function drawPolar() {
  const canvas = $("polar");
  const ctx = canvas.getContext("2d");
  const c = canvas.width / 2, r = c - 16;
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  drawWedges(ctx, c, c, r, state.msg);
  ctx.strokeStyle = "#3a4654"; ctx.fillStyle = "#9fb3c8"; ctx.font = "11px system-ui"; ctx.lineWidth = 1;
  for (const f of [1, 0.66, 0.33]) { ctx.beginPath(); ctx.arc(c, c, r * f, 0, 2 * Math.PI); ctx.stroke(); }
  ctx.fillText("front (0°)", c - 24, 11); ctx.fillText("back", c - 12, canvas.height - 2);
  ctx.beginPath(); ctx.arc(c, c, 4, 0, 2 * Math.PI); ctx.fill();
  for (const t of state.tracks) {
    // Bearing clockwise from the front; a taller box is a nearer person, drawn nearer the center.
    const a = t.yaw * Math.PI / 180;
    const d = r * Math.min(1, Math.max(0.15, 12 / Math.max(t.height_deg, 1)));
    const px = c + d * Math.sin(a), py = c - d * Math.cos(a);
    ctx.fillStyle = colorFor(t.id);
    ctx.beginPath(); ctx.arc(px, py, 7, 0, 2 * Math.PI); ctx.fill();
    ctx.fillStyle = "#fff"; ctx.fillText(`${t.id}`, px + 9, py + 4);
  }
}

// -- the floor: where people stand, in metres, the camera at the centre and its forward up -------------
// A short tail per person: their last TAIL_S seconds of world positions in a fixed ring (no growing arrays),
// turned into the camera's frame when drawn, so a tail stays on the floor while the camera turns.
const TAIL_S = 4, TAIL_N = 64;
const tails = new Map();
// The camera's position in the world (what world_x_m / world_y_m add): read back from any track with both frames.
const origin = { x: 0, y: 0 };
const RANGES = [2, 3, 4, 5, 6, 8, 10, 12, 15, 20, 25, 30, 40, 50, 75, 100];
const floorView = { range: 5 };

// world (x forward, y left) -> the camera's frame: the world turned by the heading (yaw grows to the right)
function worldToCamera(x, y, head) {
  const h = (head * Math.PI) / 180, dx = x - origin.x, dy = y - origin.y;
  return [dx * Math.cos(h) - dy * Math.sin(h), dx * Math.sin(h) + dy * Math.cos(h)];
}

function rememberPositions(msg) {
  const h = (heading(msg) * Math.PI) / 180, now = msg.timestamp || 0;
  const seen = new Set();
  for (const t of msg.tracks) {
    seen.add(t.id);
    const g = t.ground;
    if (!g) continue;
    origin.x = g.world_x_m - (g.x_m * Math.cos(h) + g.y_m * Math.sin(h));
    origin.y = g.world_y_m - (-g.x_m * Math.sin(h) + g.y_m * Math.cos(h));
    let tail = tails.get(t.id);
    if (!tail) { tail = { x: new Float64Array(TAIL_N), y: new Float64Array(TAIL_N), t: new Float64Array(TAIL_N), n: 0, head: 0 }; tails.set(t.id, tail); }
    tail.x[tail.head] = g.world_x_m; tail.y[tail.head] = g.world_y_m; tail.t[tail.head] = now;
    tail.head = (tail.head + 1) % TAIL_N; tail.n = Math.min(tail.n + 1, TAIL_N);
  }
  for (const id of tails.keys()) if (!seen.has(id)) tails.delete(id);
}

// The floor geometry in the camera frame, for fitting the scale and drawing.
function floorPoint(p, frame, head) { return frame === "world" ? worldToCamera(p[0], p[1], head) : [p[0], p[1]]; }

function drawFloor() {
  const canvas = $("floor");
  const ctx = canvas.getContext("2d");
  const msg = state.msg, head = heading(msg), now = msg ? msg.timestamp || 0 : 0;
  const c = canvas.width / 2, cy = canvas.height / 2, half = Math.min(c, cy) - 12;
  const placed = state.tracks.filter((t) => t.ground);
  // the scale: everyone, their tails and the floor geometry fit; it grows at once and shrinks only when far too big
  let need = 0;
  for (const t of placed) need = Math.max(need, Math.abs(t.ground.x_m), Math.abs(t.ground.y_m));
  for (const z of places.zones) if (z.polygon_m) for (const p of z.polygon_m) { const q = floorPoint(p, z.frame, head); need = Math.max(need, Math.abs(q[0]), Math.abs(q[1])); }
  for (const w of places.tripwires) if (w.from_m) for (const p of [w.from_m, w.to_m]) { const q = floorPoint(p, w.frame, head); need = Math.max(need, Math.abs(q[0]), Math.abs(q[1])); }
  need *= 1.15;
  if (need > floorView.range || need < floorView.range * 0.5) floorView.range = RANGES.find((v) => v >= need) || RANGES[RANGES.length - 1];
  const range = floorView.range, s = half / range;
  const P = (x, y) => [c - y * s, cy - x * s];  // forward up, left to the left
  ctx.clearRect(0, 0, canvas.width, canvas.height);

  drawWedges(ctx, c, cy, half, msg);
  // rings every `step` metres, at most five of them
  const step = [0.5, 1, 2, 5, 10, 20, 50].find((v) => range / v <= 5) || 50;
  ctx.strokeStyle = "#3a4654"; ctx.fillStyle = "#9fb3c8"; ctx.font = "11px system-ui"; ctx.lineWidth = 1;
  ctx.beginPath(); ctx.moveTo(c - half, cy); ctx.lineTo(c + half, cy); ctx.moveTo(c, cy - half); ctx.lineTo(c, cy + half); ctx.stroke();
  for (let d = step; d <= range + 1e-9; d += step) {
    ctx.beginPath(); ctx.arc(c, cy, d * s, 0, 2 * Math.PI); ctx.stroke();
    ctx.fillText(`${d} m`, c + d * s * 0.71 + 2, cy - d * s * 0.71 - 2);
  }
  ctx.fillText("front", c - 14, 10);

  for (const z of places.zones) {
    if (!z.polygon_m) continue;
    const hue = zoneHue(z.name);
    ctx.beginPath();
    let sx = 0, sy = 0;
    z.polygon_m.forEach((p, i) => { const q = floorPoint(p, z.frame, head); const [px, py] = P(q[0], q[1]); sx += px; sy += py; if (i) ctx.lineTo(px, py); else ctx.moveTo(px, py); });
    ctx.closePath();
    ctx.fillStyle = `hsla(${hue}, 70%, 55%, ${z.count > 0 ? 0.3 : 0.15})`; ctx.fill();
    ctx.strokeStyle = `hsl(${hue}, 70%, 60%)`; ctx.lineWidth = 1.5; ctx.stroke();
    ctx.fillStyle = `hsl(${hue}, 80%, 78%)`;
    ctx.fillText(`${z.name} · ${z.count}`, sx / z.polygon_m.length - 16, sy / z.polygon_m.length + 4);
  }
  for (const w of places.tripwires) {
    if (!w.from_m) continue;
    const a = floorPoint(w.from_m, w.frame, head), b = floorPoint(w.to_m, w.frame, head);
    const [ax, ay] = P(a[0], a[1]), [bx, by] = P(b[0], b[1]);
    ctx.strokeStyle = ctx.fillStyle = `hsl(${zoneHue(w.name)}, 80%, 65%)`; ctx.lineWidth = 2;
    ctx.beginPath(); ctx.moveTo(ax, ay); ctx.lineTo(bx, by); ctx.stroke();
    ctx.beginPath(); ctx.arc(bx, by, 3, 0, 2 * Math.PI); ctx.fill();  // the end it points to: left and right are seen from `from`
    const k = w.crossings || {};
    ctx.fillText(`${w.name} →${k.left_to_right ?? 0} ←${k.right_to_left ?? 0}`, (ax + bx) / 2 + 4, (ay + by) / 2 - 4);
  }

  // the camera: a small arrow pointing forward
  ctx.fillStyle = "#9fb3c8";
  ctx.beginPath(); ctx.moveTo(c, cy - 7); ctx.lineTo(c - 5, cy + 5); ctx.lineTo(c + 5, cy + 5); ctx.closePath(); ctx.fill();

  const dots = [];
  for (const t of placed) {
    const col = colorFor(t.id), tail = tails.get(t.id);
    if (tail && tail.n > 1) {
      ctx.strokeStyle = col; ctx.globalAlpha = 0.6; ctx.lineWidth = 2; ctx.beginPath();
      let started = false;
      for (let k = tail.n; k >= 1; k--) {  // oldest first
        const i = (tail.head - k + TAIL_N) % TAIL_N;
        if (now - tail.t[i] > TAIL_S) continue;
        const q = worldToCamera(tail.x[i], tail.y[i], head), [px, py] = P(q[0], q[1]);
        if (started) ctx.lineTo(px, py); else { ctx.moveTo(px, py); started = true; }
      }
      ctx.stroke(); ctx.globalAlpha = 1;
    }
    const [px, py] = P(t.ground.x_m, t.ground.y_m);
    const u = t.ground.uncertainty_m * s;
    if (u > 8) { ctx.strokeStyle = col; ctx.globalAlpha = 0.35; ctx.beginPath(); ctx.arc(px, py, u, 0, 2 * Math.PI); ctx.stroke(); ctx.globalAlpha = 1; }
    ctx.fillStyle = col; ctx.beginPath(); ctx.arc(px, py, 6, 0, 2 * Math.PI); ctx.fill();
    ctx.fillStyle = "#fff"; ctx.fillText(`${t.id}`, px + 8, py + 4);
    dots.push(`${t.id}:${px.toFixed(1)},${py.toFixed(1)}`);
  }
  // what was drawn, for tests and for anyone reading the page: the update, the scale, each dot's pixel
  Object.assign(canvas.dataset, { seq: msg ? String(msg.seq) : "", scale: s.toFixed(4), cx: String(c), cy: String(cy), range: String(range), dots: dots.join(" ") });
  const note = $("floor-note");
  note.hidden = placed.length > 0;
  if (!placed.length) {
    note.textContent = !msg || places.heightM === null ? "No positions yet."
      : !places.heightM ? "No positions: set mount.height_m (the lens height above the floor) to see where people stand."
        : state.tracks.length ? "No position yet for the people in view (too far, or their feet hidden)." : "Nobody in view.";
  }
}

// A thumbnail per track, fetched again once a second (the URL changes only with the second).
const thumb = (id) => withToken(`/tracks/${id}/view.jpg?w=64&h=48&s=${Math.floor(Date.now() / 1000)}`);

function renderList() {
  $("track-count").textContent = state.tracks.length;
  $("tracks").innerHTML = state.tracks
    .map((t) => `<tr data-id="${t.id}"><td class="id"><span style="background:${colorFor(t.id)}"></span>${t.id}</td>` +
      `<td><img class="thumb" src="${thumb(t.id)}" width="64" height="48" alt=""></td>` +
      `<td class="bearing">${t.yaw.toFixed(1)}°</td><td>${t.age}</td><td>${t.last_seen}</td></tr>`)
    .join("");
}

// -- place events: the newest first, a bounded list ------------------------------------------------
const EVENTS_MAX = 30;
function eventText(e) {
  switch (e.type) {
    case "zone_enter": return `#${e.id} entered ${e.zone}`;
    case "zone_leave": return `#${e.id} left ${e.zone}${e.dwell_s != null ? ` after ${Number(e.dwell_s).toFixed(1)} s` : ""}`;
    case "loiter": return `#${e.id} loitering in ${e.zone} (${Number(e.dwell_s).toFixed(0)} s)`;
    case "tripwire": return `#${e.id} crossed ${e.tripwire} ${e.direction === "left_to_right" ? "left → right" : "right → left"}`;
    default: return null;  // new, lost, crossed_seam: the track list shows those
  }
}

function addEvents(events, timestamp) {
  if (!events || !events.length) return;
  const list = $("events");
  const when = new Date((timestamp || Date.now() / 1000) * 1000).toLocaleTimeString();
  for (const e of events) {
    const text = eventText(e);
    if (!text) continue;
    const li = document.createElement("li");
    li.dataset.type = e.type; li.dataset.id = String(e.id);
    li.textContent = `${when} ${text}`;
    list.prepend(li);
    while (list.children.length > EVENTS_MAX) list.lastElementChild.remove();
  }
  $("events-empty").hidden = list.children.length > 0;
}

// -- zones and tripwires: counts, who, crossings ---------------------------------------------------------
function renderPlaces() {
  const card = $("places-card");
  card.hidden = !places.zones.length && !places.tripwires.length;
  if (card.hidden) return;
  const esc = (s) => String(s).replace(/[&<>"]/g, (ch) => `&#${ch.charCodeAt(0)};`);
  $("places").innerHTML = places.zones.map((z) =>
    `<tr data-zone="${esc(z.name)}"><td><span style="background:hsl(${zoneHue(z.name)},70%,55%)"></span>${esc(z.name)}</td>` +
    `<td>${z.kind}, ${z.frame}</td><td class="count">${z.count}</td><td>${z.people.map((p) => `#${p.id} ${p.dwell_s.toFixed(0)} s`).join(", ")}</td></tr>`)
    .concat(places.tripwires.map((w) =>
      `<tr data-tripwire="${esc(w.name)}"><td><span style="background:hsl(${zoneHue(w.name)},80%,65%)"></span>${esc(w.name)}</td>` +
      `<td>tripwire, ${w.frame}</td><td class="count">${(w.crossings.left_to_right || 0) + (w.crossings.right_to_left || 0)}</td>` +
      `<td>→ ${w.crossings.left_to_right || 0}, ← ${w.crossings.right_to_left || 0}</td></tr>`))
    .join("");
}

// -- a follow view: click a track to watch that person, click again to stop ----------------------------
let following = null;
$("tracks").addEventListener("click", (ev) => {
  const row = ev.target.closest("tr[data-id]");
  if (!row) return;
  const id = Number(row.dataset.id);
  following = following === id ? null : id;
  $("follow-card").hidden = following === null;
  $("follow-id").textContent = following === null ? "" : `#${following}`;
  $("follow").src = following === null ? "" : withToken(`/tracks/${following}/stream.mjpeg?w=320&h=240`);
});

// The list, the bearings and the floor are the newest update; the panorama's boxes wait for their picture.
function render() { drawPolar(); drawFloor(); renderList(); }

// -- live updates -------------------------------------------------------------------------------
function onUpdate(msg) {
  state.tracks = msg.tracks; state.size = msg.size || state.size; state.frame = msg.frame; state.msg = msg;
  rememberPositions(msg);
  remember(msg);
  addEvents(msg.events, msg.timestamp);
  render();
}

let retryMs = 500;
function connect() {
  const proto = location.protocol === "https:" ? "wss" : "ws";
  const ws = new WebSocket(withToken(`${proto}://${location.host}/ws/tracks`));
  // a restarted daemon may have another configuration: its lens height is read again
  ws.onopen = () => { state.connected = true; retryMs = 500; places.heightM = null; setConnection(true); };
  ws.onmessage = (ev) => onUpdate(JSON.parse(ev.data));
  ws.onclose = () => {
    state.connected = false; setConnection(false);
    setTimeout(connect, retryMs);
    retryMs = Math.min(retryMs * 2, 5000);
  };
  ws.onerror = () => ws.close();
}

function setConnection(online) {
  const el = $("connection");
  el.textContent = online ? "live" : "reconnecting…";
  el.className = `badge ${online ? "online" : "offline"}`;
  document.body.dataset.connected = online ? "1" : "0";
}

// -- stats, health and places, polled ---------------------------------------------------------------------
const STATS = [["camera_fps", "camera fps", 1], ["processed_fps", "processed fps", 1], ["published_fps", "updates/s", 1],
  ["detect_ms", "detect ms", 1], ["tracking_ms", "tracking ms", 2], ["budget_ms", "budget ms", 0],
  ["detect_interval", "detect every k", 0], ["frames_skipped", "skipped frames", 0], ["latency_ms_p95", "latency p95 ms", 0],
  ["uptime_s", "uptime s", 0]];

async function pollPlaces() {
  if (places.heightM === null) {
    const cfg = await fetch(withToken("/config")).then((r) => (r.ok ? r.json() : null));
    if (cfg && cfg.mount) places.heightM = Number(cfg.mount.height_m) || 0;
  }
  const r = await fetch(withToken("/zones"));
  if (!r.ok) return;
  const z = await r.json();
  places.zones = z.zones || []; places.tripwires = z.tripwires || [];
  renderPlaces();
}

async function poll() {
  try {
    const [stats, health] = await Promise.all([fetch(withToken("/stats")), fetch(withToken("/health"))].map((p) => p.then((r) => r.json())));
    $("stats").innerHTML = STATS.map(([k, label, digits]) =>
      `<dt>${label}</dt><dd data-key="${k}">${stats[k] == null ? "–" : Number(stats[k]).toFixed(digits)}</dd>`).join("");
    const h = $("health");
    h.textContent = `${health.status}: ${health.source}`;
    h.className = `badge ${health.status === "ok" ? "online" : "degraded"}`;
    // The tracks are only as new as their frame: say so when the camera has gone quiet.
    const tracks = await fetch(withToken("/tracks")).then((r) => r.json());
    const age = tracks.age_s, s = $("staleness");
    s.textContent = age == null ? "no frame yet" : age > 2 ? `stale: frame ${age.toFixed(0)} s old` : "live frame";
    s.className = `badge ${age != null && age <= 2 ? "online" : "degraded"}`;
    await pollPlaces();
    // the geometry may have arrived after the last update: draw it now, not with the next one
    drawOverlay(); drawPolar(); drawFloor();
  } catch (e) { /* the server is restarting: the next poll will tell */ }
  setTimeout(poll, 1000);
}

window.addEventListener("resize", () => { drawOverlay(); render(); });
drawFloor();
refreshPanorama();
connect();
poll();
