// roadgrade map page: published segments on a Web Mercator canvas, coloured by grade.
// Plain JavaScript, no library and no external request: the page only talks to this API.
"use strict";

(function () {
  const TILE = 256; // pixels of the whole world at zoom 0 (the usual Web Mercator convention)
  const MIN_ZOOM = 1;
  const MAX_ZOOM = 21;
  const MAX_LAT = 85.0511287798066;
  const GRADE_CLAMP_PCT = 10; // the colour scale saturates at +-10 %
  const HIT_PX = 7;
  const EARTH_CIRCUMFERENCE_M = 40075016.686;

  const canvas = document.getElementById("map");
  const ctx = canvas.getContext("2d");
  const statusEl = document.getElementById("status");

  const state = {
    features: [], // {id, props, coords: [[lon, lat]], world: [[x, y]] in 0..1}
    byId: new Map(),
    cx: 0.5, // view centre, world units (0..1)
    cy: 0.5,
    zoom: 2,
    selected: null,
    highlighted: new Set(),
    operatorToken: null,
  };

  // --- projection --------------------------------------------------------------------------

  function project(lon, lat) {
    const la = Math.max(-MAX_LAT, Math.min(MAX_LAT, lat)) * Math.PI / 180;
    return [(lon + 180) / 360, (1 - Math.log(Math.tan(la) + 1 / Math.cos(la)) / Math.PI) / 2];
  }

  function unproject(x, y) {
    const lon = x * 360 - 180;
    const lat = Math.atan(Math.sinh(Math.PI * (1 - 2 * y))) * 180 / Math.PI;
    return [lon, lat];
  }

  function worldSize() {
    return TILE * Math.pow(2, state.zoom);
  }

  function toScreen(wx, wy) {
    const s = worldSize();
    return [(wx - state.cx) * s + canvas.clientWidth / 2, (wy - state.cy) * s + canvas.clientHeight / 2];
  }

  function toWorld(sx, sy) {
    const s = worldSize();
    return [state.cx + (sx - canvas.clientWidth / 2) / s, state.cy + (sy - canvas.clientHeight / 2) / s];
  }

  // --- colours -----------------------------------------------------------------------------

  // Diverging scale (ColorBrewer RdBu, reversed): blue downhill, light grey flat, red uphill.
  const STOPS = [
    [-1.0, [33, 102, 172]],
    [-0.5, [103, 169, 207]],
    [-0.15, [209, 229, 240]],
    [0.0, [236, 236, 236]],
    [0.15, [253, 219, 199]],
    [0.5, [239, 138, 98]],
    [1.0, [178, 24, 43]],
  ];

  function gradeColour(pct) {
    if (pct === null || pct === undefined || !isFinite(pct)) return "rgb(150,150,150)";
    const t = Math.max(-1, Math.min(1, pct / GRADE_CLAMP_PCT));
    for (let i = 1; i < STOPS.length; i++) {
      if (t <= STOPS[i][0]) {
        const [t0, c0] = STOPS[i - 1];
        const [t1, c1] = STOPS[i];
        const f = (t - t0) / (t1 - t0);
        const c = c0.map((v, k) => Math.round(v + f * (c1[k] - v)));
        return `rgb(${c[0]},${c[1]},${c[2]})`;
      }
    }
    return "rgb(178,24,43)";
  }

  function pctToDeg(pct) {
    return Math.atan(pct / 100) * 180 / Math.PI;
  }

  function drawLegend() {
    const bar = document.getElementById("legend-bar");
    const g = bar.getContext("2d");
    for (let i = 0; i < bar.width; i++) {
      g.fillStyle = gradeColour((i / (bar.width - 1) * 2 - 1) * GRADE_CLAMP_PCT);
      g.fillRect(i, 0, 1, bar.height);
    }
    const ticks = document.getElementById("legend-ticks");
    ticks.textContent = "";
    for (const pct of [-10, -5, 0, 5, 10]) {
      const span = document.createElement("span");
      span.style.left = `${(pct / GRADE_CLAMP_PCT + 1) / 2 * 100}%`;
      const sign = pct > 0 ? "+" : "";
      span.textContent = `${sign}${pct}%`;
      span.appendChild(document.createElement("br"));
      span.appendChild(document.createTextNode(`${sign}${pctToDeg(pct).toFixed(1)}°`));
      ticks.appendChild(span);
    }
  }

  // --- drawing -----------------------------------------------------------------------------

  function resize() {
    const dpr = window.devicePixelRatio || 1;
    canvas.width = Math.round(canvas.clientWidth * dpr);
    canvas.height = Math.round(canvas.clientHeight * dpr);
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    draw();
  }

  function strokeFeature(f, colour, width) {
    ctx.strokeStyle = colour;
    ctx.lineWidth = width;
    ctx.beginPath();
    f.world.forEach(([wx, wy], i) => {
      const [sx, sy] = toScreen(wx, wy);
      if (i === 0) ctx.moveTo(sx, sy); else ctx.lineTo(sx, sy);
    });
    ctx.stroke();
  }

  // An arrowhead at the middle of the line shows the direction the grade refers to.
  function arrow(f, colour) {
    const pts = f.world.map(([x, y]) => toScreen(x, y));
    let total = 0;
    const seg = [];
    for (let i = 1; i < pts.length; i++) {
      const d = Math.hypot(pts[i][0] - pts[i - 1][0], pts[i][1] - pts[i - 1][1]);
      seg.push(d);
      total += d;
    }
    if (total < 40) return;
    let half = total / 2;
    for (let i = 1; i < pts.length; i++) {
      if (half <= seg[i - 1] || i === pts.length - 1) {
        const f2 = seg[i - 1] > 0 ? half / seg[i - 1] : 0;
        const x = pts[i - 1][0] + f2 * (pts[i][0] - pts[i - 1][0]);
        const y = pts[i - 1][1] + f2 * (pts[i][1] - pts[i - 1][1]);
        const a = Math.atan2(pts[i][1] - pts[i - 1][1], pts[i][0] - pts[i - 1][0]);
        ctx.fillStyle = colour;
        ctx.beginPath();
        ctx.moveTo(x + 7 * Math.cos(a), y + 7 * Math.sin(a));
        ctx.lineTo(x + 5 * Math.cos(a + 2.5), y + 5 * Math.sin(a + 2.5));
        ctx.lineTo(x + 5 * Math.cos(a - 2.5), y + 5 * Math.sin(a - 2.5));
        ctx.closePath();
        ctx.fill();
        return;
      }
      half -= seg[i - 1];
    }
  }

  function draw() {
    const w = canvas.clientWidth;
    const h = canvas.clientHeight;
    ctx.clearRect(0, 0, w, h);
    ctx.fillStyle = "#eef0f2";
    ctx.fillRect(0, 0, w, h);
    ctx.lineCap = "round";
    ctx.lineJoin = "round";
    let drawn = 0;
    for (const f of state.features) {
      strokeFeature(f, "rgba(40,40,40,0.55)", 7);
    }
    for (const f of state.features) {
      strokeFeature(f, gradeColour(f.props.mean_grade_pct), 5);
      drawn++;
    }
    for (const f of state.features) {
      if (state.highlighted.has(f.id)) strokeFeature(f, "rgba(255,200,0,0.9)", 2);
    }
    if (state.zoom >= 13) {
      for (const f of state.features) arrow(f, "rgba(20,20,20,0.8)");
    }
    if (state.selected && state.byId.has(state.selected)) {
      const f = state.byId.get(state.selected);
      strokeFeature(f, "#111", 9);
      strokeFeature(f, gradeColour(f.props.mean_grade_pct), 5);
      arrow(f, "#111");
    }
    document.body.dataset.segmentsDrawn = String(drawn);
    drawScale();
  }

  function drawScale() {
    const [, lat] = unproject(state.cx, state.cy);
    const mPerPx = EARTH_CIRCUMFERENCE_M * Math.cos(lat * Math.PI / 180) / worldSize();
    const target = mPerPx * 120;
    const pow = Math.pow(10, Math.floor(Math.log10(target)));
    const nice = [1, 2, 5, 10].map((k) => k * pow).filter((v) => v <= target).pop() || pow;
    document.getElementById("scale-bar").style.width = `${Math.round(nice / mPerPx)}px`;
    document.getElementById("scale-label").textContent = nice >= 1000 ? `${nice / 1000} km` : `${nice} m`;
  }

  // --- view --------------------------------------------------------------------------------

  function clampView() {
    state.zoom = Math.max(MIN_ZOOM, Math.min(MAX_ZOOM, state.zoom));
    state.cx = Math.max(0, Math.min(1, state.cx));
    state.cy = Math.max(0, Math.min(1, state.cy));
  }

  function zoomAt(sx, sy, dz) {
    const [wx, wy] = toWorld(sx, sy);
    state.zoom += dz;
    clampView();
    const s = worldSize();
    state.cx = wx - (sx - canvas.clientWidth / 2) / s;
    state.cy = wy - (sy - canvas.clientHeight / 2) / s;
    clampView();
    draw();
  }

  function fitWorldBox(x0, y0, x1, y1) {
    const w = Math.max(canvas.clientWidth - 60, 50);
    const h = Math.max(canvas.clientHeight - 60, 50);
    const span = Math.max((x1 - x0) / w, (y1 - y0) / h, 1e-12);
    state.zoom = Math.log2(1 / (span * TILE));
    state.cx = (x0 + x1) / 2;
    state.cy = (y0 + y1) / 2;
    clampView();
    draw();
  }

  function fitFeatures(features) {
    if (!features.length) return;
    let x0 = Infinity, y0 = Infinity, x1 = -Infinity, y1 = -Infinity;
    for (const f of features) {
      for (const [x, y] of f.world) {
        x0 = Math.min(x0, x); y0 = Math.min(y0, y); x1 = Math.max(x1, x); y1 = Math.max(y1, y);
      }
    }
    fitWorldBox(x0, y0, x1, y1);
  }

  // --- interaction -------------------------------------------------------------------------

  function distToSegment(px, py, ax, ay, bx, by) {
    const dx = bx - ax, dy = by - ay;
    const l2 = dx * dx + dy * dy;
    let t = l2 > 0 ? ((px - ax) * dx + (py - ay) * dy) / l2 : 0;
    t = Math.max(0, Math.min(1, t));
    return Math.hypot(px - (ax + t * dx), py - (ay + t * dy));
  }

  function hitTest(sx, sy) {
    let best = null;
    let bestD = HIT_PX;
    for (const f of state.features) {
      const pts = f.world.map(([x, y]) => toScreen(x, y));
      for (let i = 1; i < pts.length; i++) {
        const d = distToSegment(sx, sy, pts[i - 1][0], pts[i - 1][1], pts[i][0], pts[i][1]);
        if (d < bestD) { bestD = d; best = f; }
      }
    }
    return best;
  }

  let drag = null;
  canvas.addEventListener("pointerdown", (e) => {
    canvas.setPointerCapture(e.pointerId);
    drag = { x: e.offsetX, y: e.offsetY, cx: state.cx, cy: state.cy, moved: false };
  });
  canvas.addEventListener("pointermove", (e) => {
    if (drag) {
      const dx = e.offsetX - drag.x, dy = e.offsetY - drag.y;
      if (Math.abs(dx) + Math.abs(dy) > 3) drag.moved = true;
      if (drag.moved) {
        canvas.classList.add("dragging");
        const s = worldSize();
        state.cx = drag.cx - dx / s;
        state.cy = drag.cy - dy / s;
        clampView();
        draw();
      }
    } else {
      canvas.classList.toggle("hovering", hitTest(e.offsetX, e.offsetY) !== null);
    }
  });
  canvas.addEventListener("pointerup", (e) => {
    const wasDrag = drag && drag.moved;
    drag = null;
    canvas.classList.remove("dragging");
    if (!wasDrag) {
      const f = hitTest(e.offsetX, e.offsetY);
      if (f) selectSegment(f.id); else { state.selected = null; draw(); }
    }
  });
  canvas.addEventListener("wheel", (e) => {
    e.preventDefault();
    zoomAt(e.offsetX, e.offsetY, e.deltaY < 0 ? 0.5 : -0.5);
  }, { passive: false });
  document.getElementById("zoom-in").addEventListener("click", () => zoomAt(canvas.clientWidth / 2, canvas.clientHeight / 2, 1));
  document.getElementById("zoom-out").addEventListener("click", () => zoomAt(canvas.clientWidth / 2, canvas.clientHeight / 2, -1));
  document.getElementById("zoom-fit").addEventListener("click", () => fitFeatures(state.features));
  window.addEventListener("resize", resize);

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

  function addFeatures(collection) {
    state.features = [];
    state.byId = new Map();
    for (const feat of collection.features) {
      if (!feat.geometry || feat.geometry.type !== "LineString") continue;
      const f = {
        id: feat.properties.segment_id,
        props: feat.properties,
        coords: feat.geometry.coordinates,
        world: feat.geometry.coordinates.map(([lon, lat]) => project(lon, lat)),
      };
      state.features.push(f);
      state.byId.set(f.id, f);
    }
  }

  async function loadSegments() {
    setStatus("loading segments…");
    try {
      const fc = await getJSON("/v1/segments.geojson?profile=false");
      addFeatures(fc);
      if (state.features.length) {
        fitFeatures(state.features);
        setStatus(`${state.features.length} published segments`);
      } else {
        draw();
        setStatus("no published segments yet");
      }
      document.body.dataset.loaded = "true";
    } catch (err) {
      setStatus(`could not load segments: ${err.message}`, true);
    }
  }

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

  function median(values) {
    const v = values.filter((x) => x !== null && isFinite(x)).sort((a, b) => a - b);
    if (!v.length) return null;
    const m = Math.floor(v.length / 2);
    return v.length % 2 ? v[m] : (v[m - 1] + v[m]) / 2;
  }

  async function selectSegment(id) {
    state.selected = id;
    draw();
    const panel = document.getElementById("profile-panel");
    try {
      const feat = await getJSON(`/v1/segments/${encodeURIComponent(id)}`);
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
      const summary = state.byId.has(id) ? state.byId.get(id).props : {};
      const elevation = impliedElevation(prof.grade_deg, prof.step_m);
      document.getElementById("profile-title").textContent = `Segment ${id}`;
      const facts = document.getElementById("profile-facts");
      facts.textContent = "";
      const rows = [
        ["road", p.road_id],
        ["length", fmt(p.length_m, 0, " m")],
        ["mean grade", summary.mean_grade_pct === undefined ? "–" : `${fmt(summary.mean_grade_pct, 2, " %")} (${fmt(summary.mean_grade_deg, 2, "°")})`],
        ["OSM incline", summary.osm_incline || "–"],
        ["n_trips", p.n_trips],
        ["n_devices", p.n_devices],
        ["coverage", fmt(100 * p.coverage, 0, " %")],
        ["confidence (median spread)", `±${fmt(median(spread), 2, "°")}`],
        ["height change", elevation ? fmt(elevation[elevation.length - 1], 1, " m") : "–"],
        ["method", `${p.method}, ${p.algorithm_version}`],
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
      state.highlighted = new Set(fc.features.map((f) => f.properties.segment_id));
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
      const [x0, y1] = project(parts[0], parts[1]);
      const [x1, y0] = project(parts[2], parts[3]);
      fitWorldBox(x0, y0, x1, y1);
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

  function when(iso) {
    return iso ? iso.replace("T", " ").replace(/\.\d+Z$/, "Z") : "";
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

  // For automated checks (the browser test): where a segment is on screen now.
  window.roadgradeMap = {
    screenPointOf(id) {
      const f = state.byId.get(id);
      if (!f) return null;
      const mid = f.world[Math.floor(f.world.length / 2)];
      const prev = f.world[Math.max(Math.floor(f.world.length / 2) - 1, 0)];
      const [sx, sy] = toScreen((mid[0] + prev[0]) / 2, (mid[1] + prev[1]) / 2);
      const r = canvas.getBoundingClientRect();
      return { x: r.left + sx, y: r.top + sy };
    },
    segmentIds() { return state.features.map((f) => f.id); },
  };

  drawLegend();
  resize();
  loadSegments();
})();
