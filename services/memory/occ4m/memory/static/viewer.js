// OCC4M memory viewer: plain JS + SVG, no build step, no network beyond the memory service it came from.
// Live: Server-Sent Events from /viewer/stream (state, snapshot, events, camera, cue, plan).
// Replay: /viewer/replay/frame?name=..&index=.. gives the memory after frames 0..index of an episode.
"use strict";

const SVG_NS = "http://www.w3.org/2000/svg";
const MAP_SIZE = 640;
const MAP_PAD = 34;
const TRAIL_STEP_M = 0.005;
const TRAIL_POINTS = 400;
const LIVE_EVENTS = 500;
const CUBE_M = 0.04;   // drawn size of a cube
const COVER_M = 0.07;  // drawn diameter of a cover
const OTHER_M = 0.035;

const COLOURS = {
  red: "#e03131", green: "#2f9e44", blue: "#1c7ed6", yellow: "#f5c400", cyan: "#15aabf",
  magenta: "#d6336c", pink: "#f783ac", purple: "#7048e8", violet: "#7048e8", orange: "#f76707",
  brown: "#8d5524", black: "#222", white: "#f1f3f5", grey: "#868e96", gray: "#868e96",
};

const $ = (id) => document.getElementById(id);

const S = {
  mode: "live",
  live: { snapshot: { t: null, frame: null, objects: [] }, events: [], images: {}, lastImage: null,
          cue: null, plan: null, trails: {}, trailLast: {} },
  replay: { name: null, index: 0, n: 0, data: null, playing: false, timer: null, pending: null, busy: false },
  bounds: { live: null, replay: null },
  sse: null,
};
window.viewer = S; // for debugging and tests

// -- helpers -------------------------------------------------------------------------------------------

function el(tag, attrs, parent) {
  const e = document.createElementNS(SVG_NS, tag);
  for (const [k, v] of Object.entries(attrs || {})) if (v !== null && v !== undefined) e.setAttribute(k, v);
  if (parent) parent.appendChild(e);
  return e;
}

function html(tag, attrs, text, parent) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) e.setAttribute(k, v);
  if (text !== undefined && text !== null) e.textContent = text;
  if (parent) parent.appendChild(e);
  return e;
}

function labelColour(label) {
  for (const word of String(label).toLowerCase().split(/\s+/)) if (COLOURS[word]) return COLOURS[word];
  let h = 0;
  for (const c of String(label)) h = (h * 31 + c.charCodeAt(0)) >>> 0;
  return `hsl(${h % 360}, 65%, 48%)`;
}

function isCover(obj) { return /cover|cup|bowl|box/i.test(obj.label); }
function isCube(obj) { return /cube|block/i.test(obj.label); }
const fmt = (x, d = 2) => (x === null || x === undefined ? "–" : Number(x).toFixed(d));
const fmtPos = (p) => (p ? `(${fmt(p[0])}, ${fmt(p[1])}, ${fmt(p[2])})` : "–");

// -- the view: one function draws whatever mode is showing --------------------------------------------

function currentView() {
  if (S.mode === "replay" && S.replay.data) {
    const d = S.replay.data;
    return {
      snapshot: d.snapshot, events: d.events, trails: d.trails, cue: null, plan: S.live.plan,
      image: d.image ? { url: d.image, camera: d.camera } : null, camera: d.camera,
      source: `${d.name} · detections: ${d.source}` + (d.n_rejected ? ` · ${d.n_rejected} lines rejected` : ""),
      tEnd: d.t_end, replay: true, goal: d.goal,
    };
  }
  const L = S.live;
  const cueCam = L.cue ? L.cue.camera : null;
  const img = (cueCam && L.images[cueCam]) || L.lastImage;
  return {
    snapshot: L.snapshot, events: L.events, trails: L.trails, cue: L.cue, plan: L.plan,
    image: img ? { url: img.url, camera: img.camera } : null, camera: img ? img.calib : null,
    source: "live", tEnd: L.snapshot.t || 0, replay: false, goal: L.plan ? L.plan.goal : null,
  };
}

function render() {
  const v = currentView();
  const objs = v.snapshot.objects || [];
  $("clock-t").textContent = fmt(v.snapshot.t);
  $("clock-frame").textContent = v.snapshot.frame === null ? "–" : v.snapshot.frame;
  $("track-count").textContent = objs.length;
  const counts = { visible: 0, missing: 0, out_of_view: 0 };
  for (const o of objs) counts[o.state] = (counts[o.state] || 0) + 1;
  const sc = $("state-counts");
  sc.textContent = "";
  for (const [k, n] of Object.entries(counts)) html("span", {}, `${n} ${k.replace(/_/g, " ")}`, sc);
  $("source").textContent = v.source;
  document.body.dataset.snapshotFrame = v.snapshot.frame === null ? "" : v.snapshot.frame;
  drawMap(v);
  drawCamera(v);
  drawPlan(v);
  drawEvents(v);
}

// -- map -----------------------------------------------------------------------------------------------

function resolveTarget(target, byId) {
  if (!target) return null;
  if (target.point) return { xy: target.point, text: `place ${fmtPos(target.point)}`, bound: true };
  const o = byId[target.track_id];
  if (!o) return { xy: null, text: `${target.track_id} (not in memory)`, bound: false };
  const xy = o.inferred_position || o.position;
  const where = o.contained_in ? `inside ${o.contained_in}` : o.state.replace(/_/g, " ");
  return { xy, text: `${o.id} · ${o.label} · ${where} · ${fmtPos(xy)}`, bound: true, obj: o };
}

function mapBounds(v) {
  let nb = null; // [xmin, ymin, xmax, ymax] of what is drawn
  const add = (p) => {
    if (!p) return;
    if (!nb) nb = [p[0], p[1], p[0], p[1]];
    else nb = [Math.min(nb[0], p[0]), Math.min(nb[1], p[1]), Math.max(nb[2], p[0]), Math.max(nb[3], p[1])];
  };
  for (const o of v.snapshot.objects || []) {
    add(o.position); add(o.inferred_position);
    for (const m of o.motion_events || []) add(m.pre_motion_position);
  }
  for (const pts of Object.values(v.trails || {})) for (const p of pts) add(p);
  if (v.plan) for (const s of v.plan.steps) if (s.target && s.target.point) add(s.target.point);
  const key = v.replay ? "replay" : "live";
  let b = S.bounds[key];
  if (nb) {
    b = b ? [Math.min(b[0], nb[0]), Math.min(b[1], nb[1]), Math.max(b[2], nb[2]), Math.max(b[3], nb[3])] : nb;
    S.bounds[key] = b;
  }
  if (!b) b = [-0.25, -0.25, 0.25, 0.25];
  const cx = (b[0] + b[2]) / 2, cy = (b[1] + b[3]) / 2;
  const half = Math.max(0.2, (b[2] - b[0]) / 2 + 0.06, (b[3] - b[1]) / 2 + 0.06);
  const scale = (MAP_SIZE - 2 * MAP_PAD) / (2 * half);
  return {
    scale, half, cx, cy,
    x: (x) => MAP_PAD + (x - (cx - half)) * scale,
    y: (y) => MAP_SIZE - MAP_PAD - (y - (cy - half)) * scale,
  };
}

const tick = (v) => (Math.abs(v) < 1e-9 ? "0" : v.toFixed(1));

function drawGrid(svg, m) {
  const g = el("g", { class: "grid" }, svg);
  const step = m.half > 1.2 ? 0.5 : m.half > 0.5 ? 0.2 : 0.1;
  const lo = (c) => Math.ceil((c - m.half) / step) * step;
  for (let x = lo(m.cx); x <= m.cx + m.half + 1e-9; x += step) {
    const X = m.x(x);
    el("line", { x1: X, y1: MAP_PAD, x2: X, y2: MAP_SIZE - MAP_PAD, class: Math.abs(x) < 1e-9 ? "axis" : "" }, g);
    el("text", { x: X, y: MAP_SIZE - MAP_PAD + 14, "text-anchor": "middle" }, g).textContent = tick(x);
  }
  for (let y = lo(m.cy); y <= m.cy + m.half + 1e-9; y += step) {
    const Y = m.y(y);
    el("line", { x1: MAP_PAD, y1: Y, x2: MAP_SIZE - MAP_PAD, y2: Y, class: Math.abs(y) < 1e-9 ? "axis" : "" }, g);
    el("text", { x: MAP_PAD - 4, y: Y + 3, "text-anchor": "end" }, g).textContent = tick(y);
  }
}

function glyph(parent, obj, X, Y, px, colour) {
  if (isCover(obj)) return el("circle", { class: "glyph", cx: X, cy: Y, r: px / 2, fill: colour }, parent);
  if (isCube(obj)) {
    return el("rect", { class: "glyph", x: X - px / 2, y: Y - px / 2, width: px, height: px, rx: 2, fill: colour }, parent);
  }
  return el("circle", { class: "glyph", cx: X, cy: Y, r: px / 2, fill: colour }, parent);
}

function drawMap(v) {
  const svg = $("map");
  svg.textContent = "";
  const m = mapBounds(v);
  drawGrid(svg, m);
  const objs = v.snapshot.objects || [];
  const byId = Object.fromEntries(objs.map((o) => [o.id, o]));
  const size = (metres, min) => Math.max(min, metres * m.scale);

  // camera position (optical centre, -R^T t), when it falls on the map
  if (v.camera && v.camera.world_to_camera) {
    const T = v.camera.world_to_camera;
    const c = [0, 1, 2].map((i) => -(T[0][i] * T[0][3] + T[1][i] * T[1][3] + T[2][i] * T[2][3]));
    const X = m.x(c[0]), Y = m.y(c[1]);
    if (X > 0 && X < MAP_SIZE && Y > 0 && Y < MAP_SIZE) {
      const f = [T[2][0], T[2][1]]; // optical axis in the world, projected on the table
      const n = Math.hypot(f[0], f[1]) || 1;
      const a = Math.atan2(-f[1] / n, f[0] / n);
      const g = el("g", { class: "camera-mark", transform: `translate(${X},${Y}) rotate(${(a * 180) / Math.PI})` }, svg);
      el("path", { d: "M 12 0 L -6 -8 L -6 8 Z" }, g);
      el("title", {}, g).textContent = `camera ${v.camera.name} at ${fmtPos(c)}`;
    }
  }

  // trails
  const gt = el("g", { class: "trails" }, svg);
  for (const [id, pts] of Object.entries(v.trails || {})) {
    if (!byId[id] || pts.length < 2) continue;
    el("polyline", {
      class: "trail", "data-id": id, stroke: labelColour(byId[id].label),
      points: pts.map((p) => `${m.x(p[0]).toFixed(1)},${m.y(p[1]).toFixed(1)}`).join(" "),
    }, gt);
  }

  // pre-motion poses, with a dashed arrow to where the motion took the object
  const gp = el("g", { class: "premotions" }, svg);
  for (const o of objs) {
    const colour = labelColour(o.label);
    for (const ev of o.motion_events || []) {
      const p = ev.pre_motion_position, q = ev.position;
      const g = el("g", { class: "premotion", "data-id": o.id }, gp);
      el("line", { x1: m.x(p[0]), y1: m.y(p[1]), x2: m.x(q[0]), y2: m.y(q[1]), stroke: colour }, g);
      el("circle", { cx: m.x(p[0]), cy: m.y(p[1]), r: size(CUBE_M / 2, 5), stroke: colour }, g);
      el("title", {}, g).textContent =
        `${o.id} ${o.label}: pre-motion pose ${fmtPos(p)}, motion from t=${fmt(ev.start)} s` +
        (ev.end !== null && ev.end !== undefined ? ` to ${fmt(ev.end)} s` : " (moving)");
    }
  }

  // plan targets, numbered in execution order, joined by a dashed path
  if (v.plan) {
    const gpl = el("g", { class: "targets" }, svg);
    const pts = [];
    v.plan.steps.forEach((s, i) => {
      const r = resolveTarget(s.target, byId);
      if (!r || !r.xy) return;
      pts.push(r.xy);
      const g = el("g", { class: "target", "data-step": i }, gpl);
      const X = m.x(r.xy[0]) + 13, Y = m.y(r.xy[1]) - 13;
      el("circle", { cx: X, cy: Y, r: 8 }, g);
      el("text", { x: X, y: Y + 3.5, "text-anchor": "middle" }, g).textContent = i + 1;
      el("title", {}, g).textContent = `step ${i + 1}: ${s.skill} → ${r.text}`;
    });
    if (pts.length > 1) {
      el("polyline", { class: "target-path", points: pts.map((p) => `${m.x(p[0])},${m.y(p[1])}`).join(" ") }, gpl);
    }
  }

  // tracks: covers first, then the rest; contained objects inside their cover
  const gtr = el("g", { class: "tracks" }, svg);
  const inside = {};
  for (const o of objs) if (o.contained_in) (inside[o.contained_in] = inside[o.contained_in] || []).push(o);
  const ordered = objs.filter(isCover).concat(objs.filter((o) => !isCover(o)));
  for (const o of ordered) {
    const colour = labelColour(o.label);
    const classes = ["track", o.state, isCover(o) ? "cover" : "", o.contained_in ? "contained" : ""].join(" ");
    const g = el("g", { class: classes.trim(), "data-id": o.id, "data-label": o.label, "data-state": o.state }, gtr);
    let p = o.position;
    let px = size(isCover(o) ? COVER_M : isCube(o) ? CUBE_M : OTHER_M, isCover(o) ? 18 : 10);
    if (o.contained_in && o.inferred_position) {
      // last detected pose as a ghost, the object itself drawn inside its cover
      el("line", { class: "ghost", x1: m.x(p[0]), y1: m.y(p[1]), x2: m.x(o.inferred_position[0]), y2: m.y(o.inferred_position[1]) }, g);
      el("rect", { class: "ghost", x: m.x(p[0]) - 4, y: m.y(p[1]) - 4, width: 8, height: 8 }, g);
      const mates = inside[o.contained_in];
      const k = mates.indexOf(o), n = mates.length;
      const coverPx = size(COVER_M, 18);
      const off = n > 1 ? coverPx * 0.22 : 0;
      const ang = (2 * Math.PI * k) / Math.max(n, 1);
      p = [o.inferred_position[0], o.inferred_position[1], o.inferred_position[2]];
      px = Math.min(px, coverPx * 0.42);
      const X = m.x(p[0]) + off * Math.cos(ang), Y = m.y(p[1]) + off * Math.sin(ang);
      glyph(g, o, X, Y, px, colour);
      el("text", { x: X, y: Y + coverPx / 2 + 12, "text-anchor": "middle" }, g).textContent = `${o.id} ⊂ ${o.contained_in}`;
    } else {
      const X = m.x(p[0]), Y = m.y(p[1]);
      glyph(g, o, X, Y, px, colour);
      el("text", { x: X, y: Y - px / 2 - 4, "text-anchor": "middle" }, g).textContent = o.id;
    }
    el("title", {}, g).textContent =
      `${o.id} · ${o.label}\nstate: ${o.state}, misses: ${o.misses}\nposition: ${fmtPos(o.position)}` +
      (o.contained_in ? `\ncontained in ${o.contained_in}, inferred at ${fmtPos(o.inferred_position)}` : "") +
      `\nfirst seen ${fmt(o.first_seen)} s, last seen ${fmt(o.last_seen)} s` +
      ((o.motion_events || []).length ? `\n${o.motion_events.length} motion event(s)` : "");
  }
}

// -- camera --------------------------------------------------------------------------------------------

function project(T, K, p) {
  const c = [0, 1, 2].map((r) => T[r][0] * p[0] + T[r][1] * p[1] + T[r][2] * p[2] + T[r][3]);
  if (c[2] <= 1e-6) return null;
  return [K[0][0] * (c[0] / c[2]) + K[0][1] * (c[1] / c[2]) + K[0][2], K[1][1] * (c[1] / c[2]) + K[1][2]];
}

function drawCamera(v) {
  const img = $("camera-img");
  const ov = $("camera-overlay");
  ov.textContent = "";
  if (!v.image) {
    img.removeAttribute("src");
    $("camera-caption").textContent = v.replay ? "this episode has no images" : "no image yet";
  } else {
    if (img.getAttribute("src") !== v.image.url) img.setAttribute("src", v.image.url);
    const cam = v.image.camera;
    $("camera-caption").textContent = `${cam.name} ${cam.width}×${cam.height}`;
    ov.setAttribute("viewBox", `0 0 ${cam.width} ${cam.height}`);
    // where the memory believes each track is, reprojected into this view (eq. 1)
    if (v.camera && v.camera.K) {
      for (const o of v.snapshot.objects || []) {
        const p = o.inferred_position || o.position;
        const uv = project(v.camera.world_to_camera, v.camera.K, p);
        if (!uv || uv[0] < 0 || uv[1] < 0 || uv[0] > cam.width || uv[1] > cam.height) continue;
        const g = el("g", { class: `proj ${o.state}` }, ov);
        el("circle", { cx: uv[0], cy: uv[1], r: 2.2, fill: labelColour(o.label), stroke: "#fff", "stroke-width": 0.8,
                       "fill-opacity": o.state === "visible" ? 1 : 0.4 }, g);
        el("title", {}, g).textContent = `${o.id} ${o.label} (${o.state})`;
      }
    }
  }
  const cue = v.cue;
  const text = $("cue-text");
  if (!cue) {
    text.textContent = v.replay ? "replay: no executor cue in a recording" : "no live cue";
    return;
  }
  text.textContent = `cue: step ${cue.step + 1} ${cue.skill} → ${cue.target.track_id || fmtPos(cue.target.point)} ` +
    `at ${fmtPos(cue.world_point)} · ${cue.in_view ? "in view" : "out of view"}` +
    (cue.pixel ? ` · pixel (${fmt(cue.pixel[0], 1)}, ${fmt(cue.pixel[1], 1)})` : "");
  if (v.image && cue.pixel && cue.in_view && cue.camera === v.image.camera.name) {
    el("circle", { id: "cue-ring", cx: cue.pixel[0], cy: cue.pixel[1], r: 9, fill: "none", stroke: "#ffdc00", "stroke-width": 2 }, ov);
  }
}

// -- plan ----------------------------------------------------------------------------------------------

function drawPlan(v) {
  const ol = $("plan");
  ol.textContent = "";
  const bound = v.replay && v.plan ? " · the live plan, bound to this replayed memory" : "";
  $("plan-goal").textContent = (v.goal ? `goal: ${v.goal}` : "") + bound;
  if (!v.plan) {
    html("li", { class: "empty" }, "no plan yet", ol);
    return;
  }
  const byId = Object.fromEntries((v.snapshot.objects || []).map((o) => [o.id, o]));
  const current = v.cue ? v.cue.step : -1;
  v.plan.steps.forEach((s, i) => {
    const li = html("li", { class: i === current ? "current" : "", "data-step": i }, null, ol);
    html("span", { class: "skill" }, s.skill, li);
    const r = resolveTarget(s.target, byId);
    if (!r) { li.append("(no target)"); return; }
    if (r.obj) html("span", { class: "sw", style: `background:${labelColour(r.obj.label)}` }, null, li);
    html("span", { class: r.bound ? "bound" : "unbound" }, r.text, li);
  });
}

// -- events --------------------------------------------------------------------------------------------

function drawEvents(v) {
  const evs = v.events || [];
  $("event-count").textContent = `${evs.length}`;
  const tl = $("timeline");
  tl.textContent = "";
  const tEnd = evs.reduce((m, e) => Math.max(m, e.t), Math.max(v.tEnd || 0, 1e-3));
  const X = (t) => 6 + (t / tEnd) * 388;
  el("line", { x1: 6, y1: 30, x2: 394, y2: 30, stroke: "#c9cdd6" }, tl);
  const rows = { track_created: 6, motion_onset: 12, motion_end: 12, containment: 18, reappearance: 24 };
  const kc = { track_created: "#2563eb", motion_onset: "#ea580c", motion_end: "#a16207", containment: "#7c3aed", reappearance: "#16a34a" };
  for (const e of evs) {
    const g = el("g", {}, tl);
    el("rect", { x: X(e.t) - 1, y: rows[e.kind] || 6, width: 2.5, height: 5, fill: kc[e.kind] || "#555" }, g);
    el("title", {}, g).textContent = `${fmt(e.t)} s ${e.kind} ${e.track_id}`;
  }
  if (v.snapshot.t !== null) el("line", { x1: X(v.snapshot.t), y1: 2, x2: X(v.snapshot.t), y2: 34, stroke: "#111", "stroke-width": 1 }, tl);
  for (let k = 0; k <= 4; k++) {
    el("text", { x: X((tEnd * k) / 4), y: 42, "font-size": 8, fill: "#9aa1ad", "text-anchor": "middle" }, tl).textContent = fmt((tEnd * k) / 4, 1);
  }
  const ul = $("events");
  ul.textContent = "";
  for (const e of evs.slice(-200).reverse()) {
    const li = html("li", { class: v.replay ? "jump" : "", "data-kind": e.kind }, null, ul);
    html("span", { class: "et" }, `${fmt(e.t)} s`, li);
    html("span", { class: `ek k-${e.kind}` }, e.kind.replace(/_/g, " "), li);
    html("span", {}, `${e.track_id} ${e.label}` + (e.cover_id ? ` → ${e.cover_id}` : ""), li);
    if (v.replay && e.index !== undefined) li.addEventListener("click", () => scrubTo(e.index));
  }
}

// -- live ----------------------------------------------------------------------------------------------

function liveTrails(snapshot) {
  const L = S.live;
  for (const o of snapshot.objects || []) {
    const last = L.trailLast[o.id];
    const p = o.position;
    if (!last || Math.hypot(p[0] - last[0], p[1] - last[1]) >= TRAIL_STEP_M) {
      const pts = (L.trails[o.id] = L.trails[o.id] || []);
      pts.push([p[0], p[1]]);
      if (pts.length > TRAIL_POINTS) pts.shift();
      L.trailLast[o.id] = p;
    }
  }
}

function liveImage(info) {
  // the calibration comes from the snapshot's camera when the header gives none
  const calib = info.calib || null;
  S.live.images[info.camera.name] = { url: info.url, camera: info.camera, calib };
  S.live.lastImage = S.live.images[info.camera.name];
}

let renderQueued = false;
function scheduleRender() {
  if (renderQueued) return;
  renderQueued = true;
  requestAnimationFrame(() => { renderQueued = false; render(); });
}

function connect() {
  const es = new EventSource("/viewer/stream");
  S.sse = es;
  const conn = $("conn");
  es.onopen = () => { conn.textContent = "live"; conn.className = "conn open"; };
  es.onerror = () => { conn.textContent = "reconnecting"; conn.className = "conn closed"; };
  es.addEventListener("state", (m) => {
    const st = JSON.parse(m.data);
    const L = S.live;
    // (re)connected, or the memory was reset: the service's trails so far
    L.trails = st.trails || {}; S.bounds.live = null;
    L.trailLast = Object.fromEntries(Object.entries(L.trails).map(([id, pts]) => [id, pts[pts.length - 1]]));
    L.snapshot = st.snapshot; L.events = st.events; L.cue = st.cue; L.plan = st.plan;
    liveTrails(st.snapshot);
    for (const im of st.images) liveImage(im);
    scheduleRender();
  });
  es.addEventListener("snapshot", (m) => {
    S.live.snapshot = JSON.parse(m.data);
    liveTrails(S.live.snapshot);
    if (S.mode === "live") scheduleRender();
  });
  es.addEventListener("events", (m) => {
    const L = S.live;
    L.events = L.events.concat(JSON.parse(m.data)).slice(-LIVE_EVENTS);
    if (S.mode === "live") scheduleRender();
  });
  es.addEventListener("camera", (m) => { liveImage(JSON.parse(m.data)); if (S.mode === "live") scheduleRender(); });
  es.addEventListener("cue", (m) => { S.live.cue = JSON.parse(m.data); if (S.mode === "live") scheduleRender(); });
  es.addEventListener("plan", (m) => { S.live.plan = JSON.parse(m.data); scheduleRender(); });
}

// -- replay --------------------------------------------------------------------------------------------

async function loadEpisodes(select) {
  const res = await fetch("/viewer/replay/episodes");
  const list = res.ok ? await res.json() : [];
  const sel = $("episode");
  const keep = select || sel.value;
  sel.textContent = "";
  html("option", { value: "" }, list.length ? "choose an episode…" : "no recorded episodes offered", sel);
  for (const e of list) html("option", { value: e.name }, `${e.name} (${e.kind})`, sel);
  if (keep) sel.value = keep;
  return list;
}

function setMode(mode) {
  S.mode = mode;
  document.body.dataset.mode = mode;
  $("mode-live").classList.toggle("active", mode === "live");
  $("mode-replay").classList.toggle("active", mode === "replay");
  if (mode === "live") pause();
  render();
}

async function fetchFrame(index) {
  const r = S.replay;
  r.pending = index;
  if (r.busy) return; // the newest request wins once the one in flight returns
  r.busy = true;
  try {
    while (r.pending !== null) {
      const i = r.pending;
      r.pending = null;
      const res = await fetch(`/viewer/replay/frame?name=${encodeURIComponent(r.name)}&index=${i}`);
      if (!res.ok) {
        $("replay-note").textContent = (await res.json()).detail || res.statusText;
        break;
      }
      r.data = await res.json();
      r.index = r.data.index;
      r.n = r.data.n_frames;
      $("replay-note").textContent = "";
      const scrub = $("scrub");
      scrub.max = r.n - 1;
      scrub.value = r.index;
      scrub.disabled = false;
      $("play").disabled = false;
      $("scrub-label").textContent = `frame ${r.index + 1} / ${r.n} · t = ${fmt(r.data.t)} s`;
      document.body.dataset.replayIndex = r.index;
      if (S.mode === "replay") render();
    }
  } finally {
    r.busy = false;
  }
}

async function openEpisode(name, index) {
  const r = S.replay;
  r.name = name;
  S.bounds.replay = null;
  $("episode").value = name;
  pause();
  setMode("replay");
  $("replay-note").textContent = `replaying ${name}…`;
  // first call replays the whole episode through a fresh memory; show its last frame, then scrub
  const res = await fetch(`/viewer/replay/frame?name=${encodeURIComponent(name)}&index=0`);
  if (!res.ok) {
    $("replay-note").textContent = (await res.json()).detail || res.statusText;
    return;
  }
  const first = await res.json();
  await fetchFrame(index === undefined || index === null ? first.n_frames - 1 : Math.min(index, first.n_frames - 1));
}

function scrubTo(index) {
  if (!S.replay.name) return;
  if (S.mode !== "replay") setMode("replay");
  fetchFrame(Math.max(0, Math.min(index, S.replay.n - 1)));
}

function pause() {
  const r = S.replay;
  r.playing = false;
  if (r.timer) clearTimeout(r.timer);
  r.timer = null;
  $("play").textContent = "▶";
}

function play() {
  const r = S.replay;
  if (!r.name) return;
  if (r.playing) { pause(); return; }
  r.playing = true;
  $("play").textContent = "❚❚";
  if (r.index >= r.n - 1) r.index = -1;
  const step = async () => {
    if (!r.playing) return;
    const next = r.index + 1;
    if (next >= r.n) { pause(); return; }
    await fetchFrame(next);
    const dt = r.data && next + 1 < r.n ? 100 : 0;
    r.timer = setTimeout(step, dt);
  };
  step();
}

function wire() {
  $("mode-live").addEventListener("click", () => setMode("live"));
  $("mode-replay").addEventListener("click", () => {
    if (S.replay.name) setMode("replay");
    else $("episode").focus();
  });
  $("episode").addEventListener("change", (e) => { if (e.target.value) openEpisode(e.target.value); });
  $("scrub").addEventListener("input", (e) => scrubTo(Number(e.target.value)));
  $("play").addEventListener("click", play);
  $("upload").addEventListener("change", async (e) => {
    const file = e.target.files[0];
    if (!file) return;
    $("replay-note").textContent = `replaying ${file.name}…`;
    const res = await fetch(`/viewer/replay/upload?filename=${encodeURIComponent(file.name)}`, { method: "POST", body: file });
    const body = await res.json();
    if (!res.ok) { $("replay-note").textContent = body.detail || res.statusText; return; }
    await loadEpisodes(body.name);
    openEpisode(body.name);
  });
  document.addEventListener("keydown", (e) => {
    if (S.mode !== "replay" || e.target.tagName === "SELECT") return;
    if (e.key === "ArrowRight") scrubTo(S.replay.index + 1);
    else if (e.key === "ArrowLeft") scrubTo(S.replay.index - 1);
    else if (e.key === " ") { e.preventDefault(); play(); }
  });
}

async function main() {
  wire();
  connect();
  render();
  await loadEpisodes();
  const q = new URLSearchParams(location.search);
  if (q.get("episode")) openEpisode(q.get("episode"), q.has("index") ? Number(q.get("index")) : null);
}

main();
