// The operator's live map: one EventSource feed (`/api/events`) keeps every drone's track,
// last fix with its error circle, and no-fix marks up to date; the side panel is redrawn from
// the `panel` event each second. Text from the site (reasons, ids) only ever goes into
// textContent, never into HTML.
"use strict";

const PALETTE = ["#1e88e5", "#e53935", "#43a047", "#fb8c00", "#8e24aa", "#00acc1", "#6d4c41", "#d81b60"];
const MAX_NO_FIX_LIST = 30;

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
          marker: null, circle: null, marks: [], last: null };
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

function addFix(id, worker, fix) {
  const d = drone(id);
  d.worker = worker;
  const at = [fix.lat, fix.lon];
  d.track.addLatLng(at);
  d.last = fix;
  if (!d.marker) {
    d.marker = L.circleMarker(at, { radius: 7, weight: 2, fillOpacity: 0.9, className: "wf-drone wf-drone-" + id })
      .bindTooltip(textNode(id), { permanent: true, direction: "right", offset: [8, 0], className: "wf-label" })
      .addTo(map);
    d.circle = L.circle(at, { radius: fix.error_m, weight: 1, fillOpacity: 0.1, className: "wf-error" }).addTo(map);
  } else {
    d.marker.setLatLng(at);
    d.circle.setLatLng(at).setRadius(fix.error_m);
  }
  restyle(d);
}

function addNoFix(id, worker, mark, list) {
  const d = drone(id);
  d.worker = worker;
  if (mark.at) {
    const m = L.circleMarker(mark.at, { radius: 4, weight: 2, color: "#b71c1c", fill: false,
                                         className: "wf-nofix wf-nofix-" + id });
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
  li.className = "wf-nofix-item";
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
  for (const s of state.drones) {
    for (const fix of s.track) addFix(s.id, s.worker, fix);
    for (const mark of s.no_fixes) addNoFix(s.id, s.worker, mark, true);
    if (s.track.length === 0) drone(s.id).worker = s.worker;
  }
  drawPanel(state.panel);
}

function follow() {
  const feed = new EventSource("/api/events");
  const link = document.getElementById("link");
  feed.onopen = () => { link.textContent = "live"; link.className = "link-up"; };
  feed.onerror = () => { link.textContent = "reconnecting"; link.className = "link-down"; };
  feed.addEventListener("state", (e) => reset(JSON.parse(e.data)));
  feed.addEventListener("fix", (e) => { const m = JSON.parse(e.data); addFix(m.drone, m.worker, m.fix); });
  feed.addEventListener("nofix", (e) => { const m = JSON.parse(e.data); addNoFix(m.drone, m.worker, m.mark, true); });
  feed.addEventListener("panel", (e) => drawPanel(JSON.parse(e.data)));
}

fetch("/api/map").then((r) => r.json()).then((info) => {
  map.fitBounds(info.bounds);
  L.tileLayer("/tiles/{z}/{x}/{y}.png", { maxZoom: info.max_zoom, attribution: "edge map imagery" }).addTo(map);
  follow();
});
