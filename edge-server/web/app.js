// The operator's live map: one EventSource feed (`/api/events`) keeps every drone's track,
// last fix with its error circle, and no-fix marks up to date; the side panel is redrawn from
// the `panel` event each second. Text from the site (reasons, ids) only ever goes into
// textContent, never into HTML.
"use strict";

const PALETTE = ["#1e88e5", "#e53935", "#43a047", "#fb8c00", "#8e24aa", "#00acc1", "#6d4c41", "#d81b60"];
const MAX_NO_FIX_LIST = 30;
const MAX_TRACK_POINTS = 3600;  // as the server keeps
let seen = 0;        // number of the last event applied (the snapshot's, then each change's)
let joined = false;  // whether the server follows the site

const map = L.map("map", { zoomControl: true, preferCanvas: false });
const drones = new Map();  // id -> { worker, track: L.Polyline, marker, circle, marks: [] }
const workerColours = new Map();

function colourOf(worker) {
  if (!worker) return "#757575";
  if (!workerColours.has(worker)) {
    workerColours.set(worker, PALETTE[workerColours.size % PALETTE.length]);
  }
  return workerColours.get(worker);
}

function drone(id) {
  let d = drones.get(id);
  if (!d) {
    d = { worker: null, track: L.polyline([], { weight: 2, className: "wf-track wf-track-" + id }).addTo(map),
          points: [], marker: null, circle: null, marks: [], last: null };
    drones.set(id, d);
  }
  return d;
}

function restyle(d) {
  const colour = colourOf(d.worker);
  d.track.setStyle({ color: colour });
  if (d.marker) d.marker.setStyle({ color: colour, fillColor: colour });
  if (d.circle) d.circle.setStyle({ color: colour });
}

// A fix onto its drone's track; `redraw` false while a snapshot is replayed (drawn once after).
function addFix(id, worker, fix, redraw = true) {
  const d = drone(id);
  d.worker = worker;
  d.points.push([fix.lat, fix.lon]);
  if (d.points.length > MAX_TRACK_POINTS) d.points.shift();
  d.last = fix;
  if (redraw) draw(id, d);
}

// The track, the marker at the last fix and its error circle.
function draw(id, d) {
  d.track.setLatLngs(d.points);
  if (!d.last) return;
  const at = [d.last.lat, d.last.lon];
  if (!d.marker) {
    d.marker = L.circleMarker(at, { radius: 7, weight: 2, fillOpacity: 0.9, className: "wf-drone wf-drone-" + id })
      .bindTooltip(textNode(id), { permanent: true, direction: "right", offset: [8, 0], className: "wf-label" })
      .addTo(map);
    d.circle = L.circle(at, { radius: d.last.error_m, weight: 1, fillOpacity: 0.1, className: "wf-error" }).addTo(map);
  } else {
    d.marker.setLatLng(at);
    d.circle.setLatLng(at).setRadius(d.last.error_m);
  }
  restyle(d);
}

function addNoFix(id, worker, mark, list) {
  const d = drone(id);
  d.worker = worker;
  if (mark.at) {
    // Red: the engine found no fix; orange: the edge dropped the frame unprocessed.
    const m = L.circleMarker(mark.at, { radius: 4, weight: 2, color: mark.dropped ? "#ef6c00" : "#b71c1c",
                                         fill: false, className: "wf-nofix wf-nofix-" + id });
    // Leaflet takes a tooltip string as HTML: the reason goes in as an element's text.
    m.bindTooltip(textNode(`${id} #${mark.seq}: ${mark.reason}`));
    m.addTo(map);
    d.marks.push(m);
    if (d.marks.length > 50) map.removeLayer(d.marks.shift());
  }
  if (list) listNoFix(id, mark);
}

function textNode(text) {
  const span = document.createElement("span");
  span.textContent = text;
  return span;
}

function listNoFix(id, mark) {
  const ul = document.getElementById("nofixes");
  const li = document.createElement("li");
  li.className = "wf-nofix-item" + (mark.dropped ? " dropped" : "");
  li.dataset.drone = id;
  const code = document.createElement("span");
  code.className = "code";
  code.textContent = mark.code;
  li.append(`${new Date(mark.t_ms).toLocaleTimeString()} ${id} #${mark.seq} `, code, ` ${mark.reason}`);
  ul.prepend(li);
  while (ul.children.length > MAX_NO_FIX_LIST) ul.lastChild.remove();
}

function cell(row, text, cls) {
  const td = row.insertCell();
  td.textContent = text;
  if (cls) td.className = cls;
  return td;
}

const fmt = (v, digits, unit) => (v === null || v === undefined) ? "–" : v.toFixed(digits) + (unit || "");

function drawPanel(panel) {
  joined = panel.joined;
  showLink();
  document.getElementById("coordinator").textContent = panel.coordinator_age_s === null
    ? "no coordinator (no grants)" : `coordinator answered ${fmt(panel.coordinator_age_s, 1, " s")} ago`;
  const wbody = document.querySelector("#workers tbody");
  wbody.replaceChildren();
  for (const w of panel.workers) {
    const row = wbody.insertRow();
    row.dataset.worker = w.id;
    if (w.status_age_s > 5) row.className = "stale";
    const first = cell(row, "");
    const sw = document.createElement("span");
    sw.className = "swatch";
    sw.style.background = colourOf(w.id);
    first.append(sw, w.id);
    cell(row, fmt(w.capacity_fps, 1, "/s"));
    cell(row, fmt(w.fps, 1));
    cell(row, String(w.queue));
    cell(row, fmt(w.p50_ms, 0, " ms"));
    cell(row, fmt(w.p95_ms, 0, " ms"));
  }
  const dbody = document.querySelector("#drones tbody");
  dbody.replaceChildren();
  for (const p of panel.drones) {
    const d = drones.get(p.id);
    const row = dbody.insertRow();
    row.dataset.drone = p.id;
    const first = cell(row, "");
    const sw = document.createElement("span");
    sw.className = "swatch";
    sw.style.background = colourOf(p.worker);
    first.append(sw, p.id);
    cell(row, p.worker || "–");
    cell(row, fmt(p.granted_hz, 1, " Hz"));
    cell(row, p.fix_age_s === null ? "never" : fmt(p.fix_age_s, 1, " s ago"), p.fix_age_s > 10 ? "stale" : "");
    cell(row, d && d.last ? fmt(d.last.error_m, 1, " m") : "–");
  }
}

function reset(state) {
  for (const d of drones.values()) {
    for (const layer of [d.track, d.marker, d.circle, ...d.marks]) if (layer) map.removeLayer(layer);
  }
  drones.clear();
  document.getElementById("nofixes").replaceChildren();
  const marks = [];
  for (const s of state.drones) {
    const d = drone(s.id);
    d.worker = s.worker;
    for (const fix of s.track) addFix(s.id, s.worker, fix, false);
    draw(s.id, d);
    for (const mark of s.no_fixes) {
      addNoFix(s.id, s.worker, mark, false);
      marks.push([s.id, mark]);
    }
  }
  // The list is newest first over all drones.
  marks.sort((a, b) => a[1].t_ms - b[1].t_ms);
  for (const [id, mark] of marks.slice(-MAX_NO_FIX_LIST)) listNoFix(id, mark);
  seen = state.n;
  drawPanel(state.panel);
}

let feedOpen = false;
function showLink() {
  const link = document.getElementById("link");
  const [text, cls] = !feedOpen ? ["reconnecting", "link-down"]
    : joined ? ["live", "link-up"] : ["no site yet", "link-down"];
  link.textContent = text;
  link.className = cls;
}

// Each change applies once: those the snapshot already holds are skipped.
function fresh(m) {
  if (m.n <= seen) return false;
  seen = m.n;
  return true;
}

function follow() {
  const feed = new EventSource("/api/events");
  feed.onopen = () => { feedOpen = true; showLink(); };
  feed.onerror = () => {
    feedOpen = false;
    showLink();
    // A refusal (503: too many pages) closes the feed for good: try again later.
    if (feed.readyState === EventSource.CLOSED) setTimeout(follow, 3000);
  };
  feed.addEventListener("state", (e) => reset(JSON.parse(e.data)));
  feed.addEventListener("fix", (e) => { const m = JSON.parse(e.data); if (fresh(m)) addFix(m.drone, m.worker, m.fix); });
  feed.addEventListener("nofix", (e) => { const m = JSON.parse(e.data); if (fresh(m)) addNoFix(m.drone, m.worker, m.mark, true); });
  feed.addEventListener("panel", (e) => drawPanel(JSON.parse(e.data)));
}

fetch("/api/map").then((r) => r.json()).then((info) => {
  map.fitBounds(info.bounds);
  L.tileLayer("/tiles/{z}/{x}/{y}.png", {
    maxZoom: info.max_zoom, maxNativeZoom: info.native_zoom, bounds: info.bounds,
    attribution: "edge map imagery",
  }).addTo(map);
  follow();
});
