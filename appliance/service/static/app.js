// Live dashboard: panorama snapshots, tracks from the /ws/tracks WebSocket drawn on a canvas,
// a top-down view of bearings, the track list and /stats. Reconnects when the socket drops.
// The boxes drawn on the panorama are those of the frame the picture shows: each snapshot says its
// update number (X-Seq), the page keeps the last seconds of messages and draws the matching one.
"use strict";

const token = new URLSearchParams(location.search).get("token");
const withToken = (path) => token ? `${path}${path.includes("?") ? "&" : "?"}token=${encodeURIComponent(token)}` : path;
const $ = (id) => document.getElementById(id);

const state = { tracks: [], size: [1280, 720], frame: -1, connected: false };
// The messages of the last few seconds by seq, and what the panorama shows now.
const recent = new Map();
const RECENT_MAX = 150;
const shown = { seq: null, frame: null, msg: null, url: null };

// Same hue per ID as the server's drawings.
function colorFor(id) { return `hsl(${(id * 47 * 2) % 360}, 85%, 55%)`; }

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

// -- drawing ---------------------------------------------------------------------------------
function drawOverlay() {
  const canvas = $("overlay");
  const rect = canvas.getBoundingClientRect();
  canvas.width = rect.width; canvas.height = rect.height;
  const ctx = canvas.getContext("2d");
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  const msg = shown.msg;
  canvas.dataset.seq = msg ? String(msg.seq) : "";
  if (!msg) return;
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

function drawPolar() {
  const canvas = $("polar");
  const ctx = canvas.getContext("2d");
  const c = canvas.width / 2, r = c - 16;
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  ctx.strokeStyle = "#3a4654"; ctx.fillStyle = "#9fb3c8"; ctx.font = "11px system-ui";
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

// The list and the bearings are the newest update; the panorama's boxes wait for their picture.
function render() { drawPolar(); renderList(); }

// -- live updates -------------------------------------------------------------------------------
let retryMs = 500;
function connect() {
  const proto = location.protocol === "https:" ? "wss" : "ws";
  const ws = new WebSocket(withToken(`${proto}://${location.host}/ws/tracks`));
  ws.onopen = () => { state.connected = true; retryMs = 500; setConnection(true); };
  ws.onmessage = (ev) => {
    const msg = JSON.parse(ev.data);
    state.tracks = msg.tracks; state.size = msg.size || state.size; state.frame = msg.frame;
    remember(msg);
    render();
  };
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

// -- stats and health, polled ---------------------------------------------------------------------
const STATS = [["camera_fps", "camera fps", 1], ["processed_fps", "processed fps", 1], ["published_fps", "updates/s", 1],
  ["detect_ms", "detect ms", 1], ["tracking_ms", "tracking ms", 2], ["budget_ms", "budget ms", 0],
  ["detect_interval", "detect every k", 0], ["frames_skipped", "skipped frames", 0], ["latency_ms_p95", "latency p95 ms", 0],
  ["uptime_s", "uptime s", 0]];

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
  } catch (e) { /* the server is restarting: the next poll will tell */ }
  setTimeout(poll, 1000);
}

window.addEventListener("resize", () => { drawOverlay(); render(); });
refreshPanorama();
connect();
poll();
