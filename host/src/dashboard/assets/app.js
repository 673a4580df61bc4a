// The dashboard page: one WebSocket to the host, JSON messages of host::output::json
// (site, health, tracks, event), drawn on two canvases and three tables.
//
// State lives in window.__state (tests and curious people read it); the tables carry stable
// data- attributes (tr[data-track-id], li[data-event-id][data-event-kind], tr[data-unit-id])
// so a test can check what is shown without knowing the layout. Tables are updated as each
// message arrives; the canvases are redrawn at most once per animation frame.
"use strict";

const TRAIL_POINTS = 40;   // ~4 s of trail at the host's 10 Hz tracks messages
const MAX_EVENTS = 100;
const ALERT_KINDS = new Set(["fall", "bed_exit", "unit_offline", "sensor_fault"]);
const WARN_KINDS = new Set(["dwell_exceeded", "occupancy_exceeded", "unit_rebooted"]);
const ZONE_COLOURS = {
  bed: "#4a7bd1", chair: "#7a62c9", door: "#c9a13b", bathroom: "#3ba7a0",
  aisle: "#5b6b7d", shelf: "#8a6a4a", queue: "#b0568f", area: "#55804f",
};

const S = {
  connected: false, site: null, health: null, tracks: [], seq: null, frames: 0,
  skipped: 0, trails: {}, events: [], fallen: {}, clockOffsetMs: null, reconnects: 0,
};
window.__state = S;

function $(id) { return document.getElementById(id); }
function hue(id) { return (id * 137.508) % 360; }
function colour(id, a) { return "hsla(" + hue(id) + ", 80%, 62%, " + (a === undefined ? 1 : a) + ")"; }
function fmt(x, d) { return (x === null || x === undefined || !isFinite(x)) ? "-" : Number(x).toFixed(d); }
function cell(tr, text) { const td = document.createElement("td"); td.textContent = text; tr.appendChild(td); }

function wallTime(timeUs) {
  if (S.clockOffsetMs === null) return "";
  const d = new Date(S.clockOffsetMs + timeUs / 1000);
  return d.toLocaleTimeString();
}

// --- messages -----------------------------------------------------------------------

function onSite(m) {
  S.site = m;
  const el = $("site-name");
  el.textContent = m.site;
  el.dataset.site = m.site;
  dirty();
}

function onTracks(m) {
  if (S.seq !== null && m.seq > S.seq + 1) S.skipped += m.seq - S.seq - 1;
  S.seq = m.seq;
  S.frames += 1;
  S.clockOffsetMs = m.unix_ms - m.time_us / 1000;
  S.tracks = m.tracks;
  const alive = new Set();
  for (const t of m.tracks) {
    alive.add(String(t.id));
    const trail = S.trails[t.id] || (S.trails[t.id] = []);
    trail.push(t.position);
    if (trail.length > TRAIL_POINTS) trail.splice(0, trail.length - TRAIL_POINTS);
  }
  for (const id of Object.keys(S.trails)) if (!alive.has(id)) delete S.trails[id];
  renderTracks();
  $("clock").textContent = wallTime(m.time_us);
  document.body.dataset.frames = S.frames;
  dirty();
}

function describe(e) {
  const who = e.track != null ? "person " + e.track : "unit " + e.unit;
  const where = e.zone ? " (" + e.zone + ")" : "";
  switch (e.kind) {
    case "fall": return "FALL: " + who + " down at (" + fmt(e.position[0], 1) + ", " + fmt(e.position[1], 1) + ") m, dropped " + fmt(e.drop_m, 2) + " m" + where;
    case "fall_cleared": return who + " up again after " + fmt(e.down_s, 0) + " s" + where;
    case "bed_exit": return "BED EXIT: " + who + " " + e.stage.replace(/_/g, " ") + where;
    case "zone_entered": return who + " entered" + where + ", " + e.occupancy + " inside";
    case "zone_exited": return who + " left" + where + " after " + fmt(e.dwell_s, 0) + " s";
    case "dwell_exceeded": return who + " in" + where + " for " + fmt(e.dwell_s, 0) + " s (limit " + fmt(e.limit_s, 0) + " s)";
    case "occupancy_exceeded": return e.occupancy + " people in" + where + " (limit " + e.max + ")";
    case "line_crossed": return who + " crossed the line " + e.direction + where + " (in " + e.count_in + ", out " + e.count_out + ")";
    case "unit_offline": return "UNIT OFFLINE: " + who + (e.last_seen_us != null ? " silent since " + (wallTime(e.last_seen_us) || fmt(e.last_seen_us / 1e6, 1) + " s") : " never heard from") + ": nobody under it is watched";
    case "unit_online": return who + " back online";
    case "sensor_fault": return "SENSOR FAULT: " + who + " reports its sensor " + e.sensor;
    case "sensor_recovered": return who + " sensor streaming again";
    case "unit_rebooted": return who + " rebooted (epoch " + e.previous + " -> " + e.epoch + ")";
    default: return e.kind + ": " + who + where;
  }
}

function onEvent(e) {
  if (S.events.some(x => x.id === e.id)) return;   // resent in a snapshot
  S.events.push(e);
  S.events.sort((a, b) => a.id - b.id);
  if (S.events.length > MAX_EVENTS) S.events.splice(0, S.events.length - MAX_EVENTS);
  if (e.kind === "fall") S.fallen[e.track] = e.id;
  if (e.kind === "fall_cleared") delete S.fallen[e.track];
  renderEvents();
  renderTracks();
  dirty();
}

function onHealth(h) {
  S.health = h;
  const body = $("units").tBodies[0];
  body.textContent = "";
  for (const u of h.units) {
    const tr = document.createElement("tr");
    tr.dataset.unitId = u.unit;
    tr.dataset.online = u.online;
    cell(tr, u.unit);
    cell(tr, u.name);
    cell(tr, u.online ? "online" : (u.age_s === null ? "never seen" : "silent " + fmt(u.age_s, 0) + " s"));
    cell(tr, fmt(u.frame_rate_hz, 1));
    cell(tr, fmt(100 * u.loss_network, 1) + " %");
    cell(tr, fmt(u.latency_ms, 1));
    cell(tr, fmt(u.clock_offset_ms, 1));
    cell(tr, u.sensor);
    cell(tr, fmt(u.temperature_c, 1));
    cell(tr, u.firmware || "-");
    body.appendChild(tr);
  }
  const drops = Object.entries(h.drops).map(([k, n]) => k + " " + n).join(", ");
  $("ingest").textContent = h.accepted + " frames accepted" + (drops ? "; dropped: " + drops : "");
}

function renderTracks() {
  const body = $("tracks").tBodies[0];
  body.textContent = "";
  for (const t of S.tracks) {
    const tr = document.createElement("tr");
    tr.dataset.trackId = t.id;
    tr.dataset.state = t.state;
    tr.dataset.fallen = String(t.id in S.fallen);
    cell(tr, t.id);
    cell(tr, t.state + (t.id in S.fallen ? ", FALLEN" : ""));
    cell(tr, fmt(t.position[0], 2));
    cell(tr, fmt(t.position[1], 2));
    cell(tr, fmt(t.joints[0][2], 2));
    cell(tr, fmt(Math.hypot(t.velocity[0], t.velocity[1]), 2));
    cell(tr, t.units.join(" "));
    body.appendChild(tr);
  }
  $("track-count").textContent = S.tracks.length;
  $("track-count").dataset.count = S.tracks.length;
}

function renderEvents() {
  const list = $("events");
  list.textContent = "";
  for (const e of S.events.slice().reverse()) {
    const li = document.createElement("li");
    li.dataset.eventId = e.id;
    li.dataset.eventKind = e.kind;
    if (e.track != null) li.dataset.track = e.track;
    if (e.unit != null) li.dataset.unit = e.unit;
    li.dataset.severity = ALERT_KINDS.has(e.kind) ? "alert" : WARN_KINDS.has(e.kind) ? "warn" : "info";
    const t = document.createElement("span");
    t.className = "t";
    t.textContent = wallTime(e.time_us) || (fmt(e.time_us / 1e6, 1) + " s");
    li.appendChild(t);
    li.appendChild(document.createTextNode(describe(e)));
    list.appendChild(li);
  }
  $("event-count").textContent = S.events.length;
  $("event-count").dataset.count = S.events.length;
}

function handle(text) {
  let m;
  try { m = JSON.parse(text); } catch (err) { return; }
  switch (m.type) {
    case "site": onSite(m); break;
    case "tracks": onTracks(m); break;
    case "event": onEvent(m); break;
    case "health": onHealth(m); break;
    default: break;   // newer hosts may send more types
  }
}

// --- connection ---------------------------------------------------------------------

function connect() {
  const url = new URL("ws" + location.search, location.href);
  url.protocol = location.protocol === "https:" ? "wss:" : "ws:";
  const ws = new WebSocket(url.href);
  ws.onopen = () => {
    S.connected = true;
    // A new connection starts from the host's snapshot (ids restart if the host did).
    S.events = []; S.fallen = {}; S.trails = {}; S.seq = null;
    $("conn").textContent = "live";
    $("conn").dataset.connected = "true";
  };
  ws.onmessage = ev => handle(ev.data);
  ws.onclose = () => {
    S.connected = false;
    S.reconnects += 1;
    $("conn").textContent = "disconnected, retrying...";
    $("conn").dataset.connected = "false";
    setTimeout(connect, Math.min(10000, 500 * S.reconnects));
  };
}

// --- drawing ------------------------------------------------------------------------

let pending = false;
function dirty() {
  if (!pending) { pending = true; requestAnimationFrame(() => { pending = false; draw(); }); }
}

function bounds() {
  const pts = S.site ? S.site.outline : [];
  let x0 = Infinity, y0 = Infinity, x1 = -Infinity, y1 = -Infinity;
  for (const [x, y] of pts) { x0 = Math.min(x0, x); y0 = Math.min(y0, y); x1 = Math.max(x1, x); y1 = Math.max(y1, y); }
  if (!isFinite(x0)) return [0, 0, 10, 5];
  return [x0, y0, x1, y1];
}

function poly(ctx, pts, map) {
  ctx.beginPath();
  pts.forEach((p, i) => { const [X, Y] = map(p[0], p[1]); if (i) ctx.lineTo(X, Y); else ctx.moveTo(X, Y); });
  ctx.closePath();
}

function drawPlan() {
  const c = $("plan"), ctx = c.getContext("2d");
  ctx.clearRect(0, 0, c.width, c.height);
  if (!S.site) return;
  const [x0, y0, x1, y1] = bounds();
  const m = 24, s = Math.min((c.width - 2 * m) / (x1 - x0 || 1), (c.height - 2 * m) / (y1 - y0 || 1));
  const map = (x, y) => [m + (x - x0) * s, c.height - m - (y - y0) * s];
  ctx.lineWidth = 1;
  for (const z of S.site.zones) {
    poly(ctx, z.polygon, map);
    ctx.fillStyle = (ZONE_COLOURS[z.kind] || "#666") + "44";
    ctx.fill();
    ctx.strokeStyle = ZONE_COLOURS[z.kind] || "#666";
    ctx.stroke();
    const [X, Y] = map(z.polygon[0][0], z.polygon[0][1]);
    ctx.fillStyle = "#c8d0da"; ctx.font = "12px sans-serif";
    ctx.fillText(z.name, X + 4, Y - 4);
    if (z.count_line) {
      const [A, B] = z.count_line.map(p => map(p[0], p[1]));
      ctx.setLineDash([6, 4]); ctx.strokeStyle = "#f5b942";
      ctx.beginPath(); ctx.moveTo(A[0], A[1]); ctx.lineTo(B[0], B[1]); ctx.stroke();
      ctx.setLineDash([]);
    }
  }
  for (const u of S.site.units) {
    if (u.fov.length) {
      poly(ctx, u.fov, map);
      ctx.fillStyle = "rgba(90, 160, 255, 0.07)"; ctx.fill();
      ctx.strokeStyle = "rgba(90, 160, 255, 0.45)"; ctx.setLineDash(u.intrinsics_known ? [] : [3, 3]);
      ctx.stroke(); ctx.setLineDash([]);
    }
    const [X, Y] = map(u.position[0], u.position[1]);
    ctx.fillStyle = "#5aa0ff"; ctx.fillRect(X - 4, Y - 4, 8, 8);
    ctx.fillStyle = "#9cc4ff"; ctx.font = "11px sans-serif";
    ctx.fillText("unit " + u.id, X + 6, Y + 12);
  }
  poly(ctx, S.site.outline, map);
  ctx.strokeStyle = "#c8d0da"; ctx.lineWidth = 2; ctx.stroke(); ctx.lineWidth = 1;
  for (const t of S.tracks) {
    const trail = S.trails[t.id] || [];
    ctx.strokeStyle = colour(t.id, 0.5); ctx.lineWidth = 2;
    ctx.beginPath();
    trail.forEach((p, i) => { const [X, Y] = map(p[0], p[1]); if (i) ctx.lineTo(X, Y); else ctx.moveTo(X, Y); });
    ctx.stroke(); ctx.lineWidth = 1;
    const [X, Y] = map(t.position[0], t.position[1]);
    const fallen = t.id in S.fallen;
    ctx.beginPath(); ctx.arc(X, Y, Math.max(5, 0.22 * s), 0, 2 * Math.PI);
    ctx.fillStyle = fallen ? "rgba(255, 93, 93, 0.8)" : colour(t.id, t.state === "lost" ? 0.3 : 0.85);
    ctx.fill();
    if (fallen) { ctx.strokeStyle = "#ff5d5d"; ctx.lineWidth = 3; ctx.stroke(); ctx.lineWidth = 1; }
    ctx.fillStyle = "#fff"; ctx.font = "bold 13px sans-serif";
    ctx.fillText(String(t.id), X + 0.25 * s, Y - 0.25 * s);
  }
  // 1 m scale bar.
  ctx.strokeStyle = "#8894a3"; ctx.beginPath();
  ctx.moveTo(m, c.height - 8); ctx.lineTo(m + s, c.height - 8); ctx.stroke();
  ctx.fillStyle = "#8894a3"; ctx.font = "11px sans-serif"; ctx.fillText("1 m", m + s + 4, c.height - 4);
}

function drawSide() {
  const c = $("side"), ctx = c.getContext("2d");
  ctx.clearRect(0, 0, c.width, c.height);
  if (!S.site) return;
  const [x0, , x1] = bounds();
  const top = S.site.ceiling_m, m = 20;
  const s = Math.min((c.width - 2 * m) / (x1 - x0 || 1), (c.height - 2 * m) / top);
  const map = (x, z) => [m + (x - x0) * s, c.height - m - z * s];
  ctx.strokeStyle = "#c8d0da";
  let [A, B] = [map(x0, 0), map(x1, 0)];
  ctx.beginPath(); ctx.moveTo(A[0], A[1]); ctx.lineTo(B[0], B[1]); ctx.stroke();
  [A, B] = [map(x0, top), map(x1, top)];
  ctx.setLineDash([4, 4]); ctx.beginPath(); ctx.moveTo(A[0], A[1]); ctx.lineTo(B[0], B[1]); ctx.stroke(); ctx.setLineDash([]);
  for (const u of S.site.units) {
    const [X, Y] = map(u.position[0], u.position[2]);
    ctx.fillStyle = "#5aa0ff"; ctx.fillRect(X - 4, Y, 8, 5);
  }
  for (const t of S.tracks) {
    const fallen = t.id in S.fallen;
    ctx.strokeStyle = fallen ? "#ff5d5d" : colour(t.id, t.state === "lost" ? 0.35 : 1);
    ctx.lineWidth = 2;
    for (const [a, b] of S.site.bones) {
      const [P, Q] = [map(t.joints[a][0], t.joints[a][2]), map(t.joints[b][0], t.joints[b][2])];
      ctx.beginPath(); ctx.moveTo(P[0], P[1]); ctx.lineTo(Q[0], Q[1]); ctx.stroke();
    }
    ctx.lineWidth = 1;
    ctx.fillStyle = ctx.strokeStyle;
    for (let j = 0; j < t.joints.length; j++) {
      const [X, Y] = map(t.joints[j][0], t.joints[j][2]);
      const seen = (t.observed >> j) & 1;
      ctx.beginPath(); ctx.arc(X, Y, seen ? 3 : 2, 0, 2 * Math.PI);
      if (seen) ctx.fill(); else ctx.stroke();
    }
    const [X, Y] = map(t.joints[0][0], t.joints[0][2]);
    ctx.fillStyle = "#fff"; ctx.font = "bold 12px sans-serif"; ctx.fillText(String(t.id), X + 6, Y - 6);
  }
}

function draw() { drawPlan(); drawSide(); }

connect();
