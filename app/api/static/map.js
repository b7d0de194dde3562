// roadgrade map page: the service's vector tiles drawn by MapLibre GL JS with /v1/style.json.
// Everything is loaded from this service (the page's CSP allows nothing else, unless the
// operator configured a basemap style); MapLibre is vendored under /static (make map-assets).
import { Map as MapLibreMap, Popup, ScaleControl, prewarm } from "./maplibre-gl.mjs";

prewarm(); // start MapLibre's worker while the style is fetched

const SOURCE = "roadgrade";
const GRADE_LAYER = "segments";
const HIT_PX = 6;
const LEGEND_TICKS_PCT = [-10, -5, 0, 5, 10];

const statusEl = document.getElementById("status");
const state = { selected: null, highlighted: [], operatorToken: null };

function when(iso) {
  return iso ? iso.replace("T", " ").replace(/\.\d+Z$/, "Z") : "";
}

function pctToDeg(pct) {
  return Math.atan(pct / 100) * 180 / Math.PI;
}

function gradeText(pct, deg) {
  if (pct === null || pct === undefined) return "no estimate";
  const sign = pct > 0 ? "+" : "";
  return `${sign}${Number(pct).toFixed(1)} % (${sign}${Number(deg).toFixed(2)}°)`;
}

function osmIncline(pct) {
  if (pct === null || pct === undefined) return "–";
  const v = Math.round(pct * 10) / 10;
  return v === 0 ? "0%" : `${v}%`;
}

// --- legend: the style's own ramp (metadata "roadgrade:grade_ramp_pct") ----------------------

function hexRgb(hex) {
  const v = parseInt(hex.slice(1), 16);
  return [(v >> 16) & 255, (v >> 8) & 255, v & 255];
}

function rampColour(ramp, pct) {
  if (pct <= ramp[0][0]) return hexRgb(ramp[0][1]);
  for (let i = 1; i < ramp.length; i++) {
    if (pct <= ramp[i][0]) {
      const [p0, c0] = ramp[i - 1];
      const [p1, c1] = ramp[i];
      const f = (pct - p0) / (p1 - p0);
      const a = hexRgb(c0), b = hexRgb(c1);
      return a.map((v, k) => Math.round(v + f * (b[k] - v)));
    }
  }
  return hexRgb(ramp[ramp.length - 1][1]);
}

function drawLegend(ramp) {
  const lo = ramp[0][0], hi = ramp[ramp.length - 1][0];
  const bar = document.getElementById("legend-bar");
  const g = bar.getContext("2d");
  for (let i = 0; i < bar.width; i++) {
    const [r, gr, b] = rampColour(ramp, lo + (hi - lo) * i / (bar.width - 1));
    g.fillStyle = `rgb(${r},${gr},${b})`;
    g.fillRect(i, 0, 1, bar.height);
  }
  const ticks = document.getElementById("legend-ticks");
  ticks.textContent = "";
  for (const pct of LEGEND_TICKS_PCT) {
    const span = document.createElement("span");
    span.style.left = `${(pct - lo) / (hi - lo) * 100}%`;
    const sign = pct > 0 ? "+" : "";
    span.textContent = `${sign}${pct}%`;
    span.appendChild(document.createElement("br"));
    span.appendChild(document.createTextNode(`${sign}${pctToDeg(pct).toFixed(1)}°`));
    ticks.appendChild(span);
  }
}

// --- API ---------------------------------------------------------------------------------

function setStatus(text, isError) {
  statusEl.textContent = text;
  statusEl.classList.toggle("error", Boolean(isError));
}

async function getJSON(path, token) {
  const headers = token ? { Authorization: `Bearer ${token}` } : {};
  const r = await fetch(path, { headers });
  if (!r.ok) {
    let detail = r.statusText;
    try {
      const body = await r.json();
      detail = typeof body.detail === "string" ? body.detail : body.detail.map((d) => d.msg).join("; ");
    } catch (_) { /* not JSON */ }
    throw new Error(`${r.status}: ${detail}`);
  }
  return r.json();
}

// --- the map ------------------------------------------------------------------------------

// A configured basemap (ROADGRADE_MAP_BASEMAP_STYLE_URL) goes under the grade layers: its
// sources and layers first, ours (but our background) on top, our sprite under the id
// "roadgrade" beside the basemap's.
async function withBasemap(style) {
  const url = style.metadata && style.metadata["roadgrade:basemap_style_url"];
  if (!url) return style;
  try {
    const base = await (await fetch(url)).json();
    const sprites = [];
    if (typeof base.sprite === "string") sprites.push({ id: "default", url: base.sprite });
    else if (Array.isArray(base.sprite)) sprites.push(...base.sprite);
    sprites.push({ id: SOURCE, url: style.sprite });
    const ours = style.layers.filter((l) => l.type !== "background").map((l) => {
      if (!l.layout || !l.layout["icon-image"]) return l;
      return { ...l, layout: { ...l.layout, "icon-image": `${SOURCE}:${l.layout["icon-image"]}` } };
    });
    return {
      ...base,
      sprite: sprites,
      sources: { ...base.sources, ...style.sources },
      layers: [...base.layers, ...ours],
      metadata: { ...(base.metadata || {}), ...style.metadata },
    };
  } catch (err) {
    setStatus(`basemap not loaded (${err.message}); drawing the road network alone`, true);
    return style;
  }
}

// The style's source names the TileJSON; it is read here with the style (both preloaded by
// the page) and written into the source, so that MapLibre asks for the tiles as soon as it has
// the style instead of fetching the TileJSON first.
function withTileJSON(style, tilejson) {
  const sources = { ...style.sources };
  const source = sources[SOURCE];
  if (source && tilejson && source.url && source.url.endsWith("/v1/tiles.json")) {
    const { url: _url, ...rest } = source;
    sources[SOURCE] = {
      ...rest,
      tiles: tilejson.tiles,
      minzoom: tilejson.minzoom,
      maxzoom: tilejson.maxzoom,
      bounds: tilejson.bounds,
      attribution: tilejson.attribution,
    };
  }
  return { ...style, sources };
}

performance.mark("roadgrade:module");
const [style, tilejson] = await Promise.all([
  getJSON("/v1/style.json"),
  getJSON("/v1/tiles.json").catch(() => null), // without it, MapLibre reads the style's url
]);
// [west, south, east, north] of the published segments (null before any is published)
const extent = style.metadata["roadgrade:published_bounds"];
const ramp = style.metadata["roadgrade:grade_ramp_pct"];
drawLegend(ramp);

const map = new MapLibreMap({
  container: "map",
  style: await withBasemap(withTileJSON(style, tilejson)),
  hash: true, // the address keeps the view: #zoom/lat/lon; else the published extent
  bounds: window.location.hash || !extent ? undefined : [[extent[0], extent[1]], [extent[2], extent[3]]],
  fitBoundsOptions: { padding: 40 },
  fadeDuration: 0,
  attributionControl: false,
  canvasContextAttributes: { preserveDrawingBuffer: true }, // lets tests read the pixels
});
performance.mark("roadgrade:map-created");
map.addControl(new ScaleControl({ unit: "metric" }), "bottom-right");

function highlight() {
  const ids = state.selected ? [...state.highlighted, state.selected] : state.highlighted;
  if (map.getLayer("segments-highlight")) {
    map.setFilter("segments-highlight", ["in", ["get", "segment_id"], ["literal", ids]]);
  }
}

function zoomToData() {
  if (!extent) return;
  map.fitBounds([[extent[0], extent[1]], [extent[2], extent[3]]], { padding: 40, animate: false });
  document.body.dataset.zoomedToData = String(Number(document.body.dataset.zoomedToData || 0) + 1);
}

// the published segment under a point (a few pixels of slack), or null
function segmentAt(point) {
  const box = [[point.x - HIT_PX, point.y - HIT_PX], [point.x + HIT_PX, point.y + HIT_PX]];
  const found = map.queryRenderedFeatures(box, { layers: [GRADE_LAYER] });
  return found.length ? found[0] : null;
}

const tooltip = new Popup({ closeButton: false, closeOnClick: false, className: "tooltip", offset: 12 });

map.on("mousemove", (e) => {
  const f = segmentAt(e.point);
  document.getElementById("map").classList.toggle("hovering", f !== null);
  if (!f) { tooltip.remove(); return; }
  const p = f.properties;
  const box = document.createElement("div");
  const title = document.createElement("div");
  title.className = "tooltip-title";
  title.textContent = p.segment_id;
  const grade = document.createElement("div");
  grade.textContent = gradeText(p.grade_pct, p.grade_deg);
  const trips = document.createElement("div");
  trips.textContent = `${p.n_trips} trips, ${p.n_devices} devices, ${Math.round(p.length_m)} m`;
  box.append(title, grade, trips);
  tooltip.setLngLat(e.lngLat).setDOMContent(box).addTo(map);
});
map.on("mouseout", () => tooltip.remove());
map.on("click", (e) => {
  const f = segmentAt(e.point);
  if (f) selectSegment(f.properties.segment_id);
  else { state.selected = null; highlight(); }
});

document.getElementById("zoom-in").addEventListener("click", () => map.zoomIn({ animate: false }));
document.getElementById("zoom-out").addEventListener("click", () => map.zoomOut({ animate: false }));
document.getElementById("zoom-fit").addEventListener("click", zoomToData);

// Progress marks on <body> for people and for the browser test (which waits on selectors):
// data-first-tile-ms when the first tile of ours is drawn, data-loaded once the view is idle.
let tileSeen = false;
map.on("data", (e) => {
  if (e.dataType === "source" && e.sourceId === SOURCE && e.tile) tileSeen = true;
});
map.on("render", () => {
  if (tileSeen && !document.body.dataset.firstTileMs) {
    document.body.dataset.firstTileMs = String(Math.round(performance.now())); // since navigation
  }
});
map.on("idle", () => {
  document.body.dataset.loaded = "true";
  document.body.dataset.zoom = map.getZoom().toFixed(2);
});
map.on("load", () => performance.mark("roadgrade:style-loaded"));
map.on("load", () => setStatus("zoom in for arrows, hover or click a segment"));
map.on("error", (e) => setStatus(`map: ${e.error && e.error.message}`, true));

// For automated checks (the browser test): where a lon/lat is on the page now.
window.roadgradeMap = {
  map,
  screenPointOf(lon, lat) {
    const p = map.project([lon, lat]);
    const r = map.getContainer().getBoundingClientRect();
    return { x: r.left + p.x, y: r.top + p.y };
  },
};

// --- profile panel -----------------------------------------------------------------------

const SVG_NS = "http://www.w3.org/2000/svg";

function svgEl(name, attrs, parent) {
  const el = document.createElementNS(SVG_NS, name);
  for (const [k, v] of Object.entries(attrs)) el.setAttribute(k, String(v));
  if (parent) parent.appendChild(el);
  return el;
}

function niceRange(lo, hi) {
  if (!isFinite(lo) || !isFinite(hi)) return [-1, 1];
  if (hi - lo < 1e-9) { lo -= 1; hi += 1; }
  const pad = (hi - lo) * 0.08;
  return [lo - pad, hi + pad];
}

// Line plot of ys (null = gap) against xs; band = [lower, upper] arrays or null.
function plot(svg, xs, ys, opts) {
  svg.textContent = "";
  const W = 360, H = 170, L = 46, R = 10, T = 16, B = 26;
  const finite = ys.filter((v) => v !== null && isFinite(v));
  let lo = Math.min(...finite), hi = Math.max(...finite);
  if (opts.band) {
    opts.band[0].forEach((v) => { if (v !== null && isFinite(v)) lo = Math.min(lo, v); });
    opts.band[1].forEach((v) => { if (v !== null && isFinite(v)) hi = Math.max(hi, v); });
  }
  if (opts.includeZero) { lo = Math.min(lo, 0); hi = Math.max(hi, 0); }
  [lo, hi] = niceRange(lo, hi);
  const xmax = Math.max(xs[xs.length - 1] || 1, 1e-9);
  const X = (x) => L + x / xmax * (W - L - R);
  const Y = (y) => T + (hi - y) / (hi - lo) * (H - T - B);
  for (let k = 0; k <= 4; k++) {
    const v = lo + (hi - lo) * k / 4;
    svgEl("line", { x1: L, x2: W - R, y1: Y(v), y2: Y(v), class: "grid" }, svg);
    svgEl("text", { x: L - 4, y: Y(v) + 3, "text-anchor": "end" }, svg).textContent = v.toFixed(Math.abs(hi - lo) < 5 ? 1 : 0);
  }
  if (lo < 0 && hi > 0) svgEl("line", { x1: L, x2: W - R, y1: Y(0), y2: Y(0), class: "zero" }, svg);
  svgEl("line", { x1: L, x2: L, y1: T, y2: H - B, class: "axis" }, svg);
  svgEl("line", { x1: L, x2: W - R, y1: H - B, y2: H - B, class: "axis" }, svg);
  for (let k = 0; k <= 4; k++) {
    const x = xmax * k / 4;
    const anchor = k === 0 ? "start" : k === 4 ? "end" : "middle";
    svgEl("text", { x: X(x), y: H - B + 13, "text-anchor": anchor }, svg).textContent = x.toFixed(0);
  }
  svgEl("text", { x: W - R, y: H - 2, "text-anchor": "end" }, svg).textContent = "distance along the segment (m)";
  svgEl("text", { x: L, y: T - 5 }, svg).textContent = opts.unit;
  if (opts.band) {
    // one polygon per run of known bins
    let run = [];
    const flush = () => {
      if (run.length > 1) {
        const top = run.map((i) => `${X(xs[i])},${Y(opts.band[1][i])}`);
        const bottom = run.slice().reverse().map((i) => `${X(xs[i])},${Y(opts.band[0][i])}`);
        svgEl("polygon", { points: top.concat(bottom).join(" "), class: "band" }, svg);
      }
      run = [];
    };
    xs.forEach((_, i) => {
      if (opts.band[0][i] !== null && opts.band[1][i] !== null && isFinite(opts.band[0][i])) run.push(i); else flush();
    });
    flush();
  }
  let d = "";
  let pen = false;
  xs.forEach((x, i) => {
    const v = ys[i];
    if (v === null || !isFinite(v)) { pen = false; return; }
    d += `${pen ? "L" : "M"}${X(x).toFixed(1)},${Y(v).toFixed(1)}`;
    pen = true;
  });
  svgEl("path", { d, class: `line ${opts.cls}` }, svg);
}

// Elevation relative to the start: the integral of tan(grade) over distance, unknown bins
// filled by linear interpolation between their known neighbours.
function impliedElevation(gradeDeg, stepM) {
  const n = gradeDeg.length;
  const known = [];
  gradeDeg.forEach((g, i) => { if (g !== null && isFinite(g)) known.push(i); });
  const filled = new Array(n).fill(0);
  if (!known.length) return null;
  for (let i = 0; i < n; i++) {
    let j = 0;
    while (j < known.length && known[j] < i) j++;
    if (j < known.length && known[j] === i) filled[i] = gradeDeg[i];
    else if (j === 0) filled[i] = gradeDeg[known[0]];
    else if (j === known.length) filled[i] = gradeDeg[known[known.length - 1]];
    else {
      const a = known[j - 1], b = known[j];
      filled[i] = gradeDeg[a] + (gradeDeg[b] - gradeDeg[a]) * (i - a) / (b - a);
    }
  }
  const h = [0];
  for (let i = 1; i < n; i++) {
    const slope = (Math.tan(filled[i - 1] * Math.PI / 180) + Math.tan(filled[i] * Math.PI / 180)) / 2;
    h.push(h[i - 1] + slope * stepM);
  }
  return h;
}

function fmt(v, digits, unit) {
  return v === null || v === undefined || !isFinite(v) ? "–" : `${Number(v).toFixed(digits)}${unit || ""}`;
}

async function selectSegment(id) {
  state.selected = id;
  highlight();
  const panel = document.getElementById("profile-panel");
  try {
    const feat = await getJSON(`/ogc/collections/segments/items/${encodeURIComponent(id)}?profile=true`);
    if (state.selected !== id) return;
    const p = feat.properties;
    const prof = p.profile;
    const n = prof.grade_deg.length;
    const xs = Array.from({ length: n }, (_, i) => i * prof.step_m);
    const pct = prof.grade_deg.map((g) => (g === null ? null : 100 * Math.tan(g * Math.PI / 180)));
    const spread = prof.spread_deg || new Array(n).fill(null);
    const band = [
      prof.grade_deg.map((g, i) => (g === null || spread[i] === null ? null : 100 * Math.tan((g - spread[i]) * Math.PI / 180))),
      prof.grade_deg.map((g, i) => (g === null || spread[i] === null ? null : 100 * Math.tan((g + spread[i]) * Math.PI / 180))),
    ];
    const elevation = impliedElevation(prof.grade_deg, prof.step_m);
    document.getElementById("profile-title").textContent = `Segment ${id}`;
    const facts = document.getElementById("profile-facts");
    facts.textContent = "";
    const rows = [
      ["road", p.road_id],
      ["length", fmt(p.length_m, 0, " m")],
      ["mean grade", gradeText(p.mean_grade_pct, p.mean_grade_deg)],
      ["steepest", gradeText(p.max_grade_pct, p.max_grade_deg)],
      ["OSM incline", osmIncline(p.mean_grade_pct)],
      ["n_trips", p.n_trips],
      ["n_devices", p.n_devices],
      ["coverage", fmt(100 * p.coverage, 0, " %")],
      ["confidence (median spread)", `±${fmt(p.spread_median_deg, 2, "°")}`],
      ["height change", elevation ? fmt(elevation[elevation.length - 1], 1, " m") : "–"],
      ["updated", when(p.updated_at)],
    ];
    for (const [k, v] of rows) {
      const dt = document.createElement("dt"); dt.textContent = k; facts.appendChild(dt);
      const dd = document.createElement("dd"); dd.textContent = String(v); facts.appendChild(dd);
    }
    plot(document.getElementById("grade-plot"), xs, pct, { band, includeZero: true, unit: "grade %", cls: "grade" });
    if (elevation) {
      plot(document.getElementById("elevation-plot"), xs, elevation, { band: null, includeZero: true, unit: "m", cls: "elevation" });
    } else {
      document.getElementById("elevation-plot").textContent = "";
    }
    panel.dataset.segmentId = id;
    panel.hidden = false;
    setStatus(`segment ${id}`);
  } catch (err) {
    setStatus(`could not load segment ${id}: ${err.message}`, true);
  }
}

// --- bbox search -------------------------------------------------------------------------

document.getElementById("bbox-form").addEventListener("submit", async (e) => {
  e.preventDefault();
  const raw = document.getElementById("bbox-input").value.replace(/\s+/g, "");
  const parts = raw.split(",").map(Number);
  const box = document.getElementById("search-results");
  const list = document.getElementById("search-list");
  const summary = document.getElementById("search-summary");
  if (parts.length !== 4 || parts.some((v) => !isFinite(v))) {
    setStatus("bbox: enter minlon,minlat,maxlon,maxlat", true);
    return;
  }
  try {
    const fc = await getJSON(`/v1/segments?bbox=${encodeURIComponent(raw)}&limit=1000`);
    list.textContent = "";
    state.highlighted = fc.features.map((f) => f.properties.segment_id);
    highlight();
    for (const f of fc.features) {
      const li = document.createElement("li");
      const b = document.createElement("button");
      b.type = "button";
      b.textContent = f.properties.segment_id;
      b.addEventListener("click", () => selectSegment(f.properties.segment_id));
      li.appendChild(b);
      li.appendChild(document.createTextNode(` ${f.properties.length_m.toFixed(0)} m, ${f.properties.n_trips} trips`));
      list.appendChild(li);
    }
    summary.textContent = `${fc.features.length} published segments in ${raw}${fc.next_cursor ? " (first page)" : ""}`;
    box.hidden = false;
    map.fitBounds([[parts[0], parts[1]], [parts[2], parts[3]]], { padding: 30, animate: false });
    setStatus(`${fc.features.length} segments found`);
  } catch (err) {
    setStatus(`search failed: ${err.message}`, true);
  }
});

// --- operator view -----------------------------------------------------------------------

function cell(tr, text, cls) {
  const td = document.createElement("td");
  td.textContent = text === null || text === undefined ? "" : String(text);
  if (cls) td.className = cls;
  tr.appendChild(td);
}

function fillTable(id, rows, render) {
  const tbody = document.querySelector(`#${id} tbody`);
  tbody.textContent = "";
  for (const row of rows) {
    const tr = document.createElement("tr");
    render(tr, row);
    tbody.appendChild(tr);
  }
}

async function loadOperatorView() {
  const token = state.operatorToken;
  const panel = document.getElementById("operator-panel");
  try {
    const [stats, trips, jobs, push] = await Promise.all([
      getJSON("/v1/admin/stats", token),
      getJSON("/v1/admin/trips?limit=50", token),
      getJSON("/v1/admin/aggregations?limit=20", token),
      getJSON("/v1/admin/push-sessions?limit=20", token),
    ]);
    const counts = Object.entries(stats.trips).map(([k, v]) => `${k} ${v}`).join(", ");
    document.getElementById("operator-stats").textContent =
      `trips: ${counts}; segments ${stats.segments} (${stats.dirty_segments} dirty), ` +
      `published ${stats.published_segments} of ${stats.estimates} estimates (k = ${stats.min_devices})`;
    fillTable("trips-table", trips, (tr, t) => {
      cell(tr, t.trip_id); cell(tr, t.device_id); cell(tr, t.status, `st-${t.status}`);
      cell(tr, when(t.updated_at)); cell(tr, t.reason, "reason");
    });
    fillTable("jobs-table", jobs, (tr, j) => {
      cell(tr, j.job_id); cell(tr, j.status, `st-${j.status}`); cell(tr, `${j.n_done}/${j.n_segments}`);
      cell(tr, when(j.created_at)); cell(tr, j.error, "reason");
    });
    fillTable("push-table", push.sessions, (tr, s) => {
      cell(tr, s.session_id); cell(tr, s.part); cell(tr, s.status, `st-${s.status}`);
      cell(tr, s.n_messages); cell(tr, when(s.last_seen_at)); cell(tr, s.trip_id || s.notice);
    });
    panel.hidden = false;
    setStatus("operator view loaded");
  } catch (err) {
    panel.hidden = true;
    setStatus(`operator view: ${err.message}`, true);
  }
}

document.getElementById("operator-form").addEventListener("submit", (e) => {
  e.preventDefault();
  const token = document.getElementById("operator-token").value.trim();
  if (!token) { setStatus("enter an operator token", true); return; }
  state.operatorToken = token; // kept in this page's memory only
  loadOperatorView();
});
