// The review page and the queue page of `walkit-data review` (no network beyond this server).
// Times from /api/trial are nanoseconds relative to t0_ns (a string: int64 does not fit a
// JavaScript number); absolute times for review.json are rebuilt with BigInt.
"use strict";

// The server reads each trial's camera in one pass, forwards: the page asks for frames in an
// order that keeps it there (ahead within the server's 60 frames of read-on, the few behind
// the cursor farthest first, so that they take one new pass, not one each).
const PREFETCH_AHEAD = 40; // frames fetched and decoded ahead of the cursor (1.3 s at 30/s)
const PREFETCH_BEHIND = 10;
const PREFETCH_FIRST = 10; // the nearest frames ahead come before those behind
const PREFETCH_INFLIGHT = 4; // requests at once (the browser opens 6 connections per server)
const KEEP_DECODED = 100; // frames kept decoded (both images: about 2.4 MB a frame at 640x480)
const DRAG_THRESHOLD_PX = 4; // a press that moves less is a click: it selects, never moves
const HIT_PX = 6; // how near a boundary a press grabs it
const MIN_BAND_PX = 6; // an uncertainty band is never drawn narrower
const MAX_PX_PER_FRAME = 40; // deepest zoom
const FRAME_ZOOM_PX = 24; // "frames" zoom: one camera frame this wide
const KINDS = ["rgb", "depth"];
const FALLBACK_PALETTE = { classes: {}, band: "#999999", contact: "#333333", dropout: "#ff4d4d", traces: {} };
const CURSOR_COLOUR = "#e4007c"; // outside the class palette, so never read as a label
const SELECTED_COLOUR = "#000000";
const BOUNDARY_COLOUR = "#555555";

// Measurements read by the browser tests and bench/review.py: key press to image decoded and
// drawn, page open, playback.
const metrics = { steps: [], depthSteps: [], openMs: null, playback: null };
window.walkitReview = { metrics };

// ---- requests ----------------------------------------------------------------------------

function configToken() {
  // The server puts its per-run token into the page it serves (absent on older servers).
  const element = document.getElementById("walkit-config");
  if (!element) return "";
  try {
    const config = JSON.parse(element.textContent || "{}");
    return typeof config.token === "string" ? config.token : "";
  } catch (error) {
    return "";
  }
}

function token() {
  // This run's token: the server writes it into its own pages (no other site can read them).
  return configToken();
}

function authHeaders(headers = {}) {
  const value = token();
  return value ? { ...headers, "X-Walkit-Token": value } : headers;
}

async function getJson(url) {
  // Throws an Error whose message says why (the server's own reason when it gave one).
  let response;
  try {
    response = await fetch(url, { headers: authHeaders() });
  } catch (error) {
    throw new Error(`the server does not answer (${error.message})`);
  }
  const body = await response.json().catch(() => ({}));
  if (!response.ok) throw new Error(body.error || `HTTP ${response.status} ${response.statusText}`);
  return body;
}

function showMessage(text, isError) {
  const box = document.getElementById("message");
  box.textContent = text;
  box.className = isError ? "error" : "";
}

// ---- queue page --------------------------------------------------------------------------

async function showQueue() {
  let body;
  try {
    body = await getJson("/api/queue");
  } catch (error) {
    return showMessage(error.message, true);
  }
  const rows = document.querySelector("#queue tbody");
  for (const item of body.trials) {
    const row = rows.insertRow();
    row.dataset.trial = item.trial;
    if (item.review_status && item.review_status !== "pending") row.className = "reviewed";
    const link = document.createElement("a");
    link.href = `/review/${item.trial}`;
    link.textContent = item.trial;
    row.insertCell().append(link);
    row.insertCell().textContent = item.circuit || "";
    const verdict = row.insertCell();
    verdict.textContent = item.verdict;
    verdict.className = item.verdict;
    row.insertCell().textContent = item.widest_uncertainty_ms ?? "";
    const status = row.insertCell();
    status.textContent = item.review_problem || item.review_status || "not reviewed";
    status.className = item.review_problem ? "error" : item.review_status || "";
    row.insertCell().textContent = item.corrections;
    const report = row.insertCell();
    if (item.report_page) {
      const page = document.createElement("a");
      page.href = item.report_page;
      page.textContent = "QC";
      report.append(page);
    }
  }
}

// ---- review page: state ------------------------------------------------------------------

const state = {
  data: null,
  palette: FALLBACK_PALETTE,
  period: 1e9 / 30, // camera frame period (ns), measured on load
  frame: 0,
  view: { t0: 0, t1: 1 }, // the timeline's visible time range (relative ns)
  playing: null,
  speed: 1,
  selected: 0,
  final: [], // final transitions as shown: {index, from_label, to_label, t, original, band}
  // review.json's corrections: `saved` is the history as loaded or last saved, every one in
  // order and never changed here; `corrections` holds the unsaved one per transition (index ->
  // correction), appended to the history on save. t_ns/previous_t_ns are BigInt.
  saved: [],
  corrections: new Map(),
  status: "pending",
  version: 0,
  undo: [], // moves since the last save: {before, after (snapshots), move: {index, t}}
  redo: [],
  savedJson: "", // reviewJson() as last loaded or saved: the page is dirty when it differs
  base: { status: "pending", note: "" },
  pointer: null, // a press on the timeline: {mode, k, x0, moved, t}
  keyAt: null,
  leaving: false,
  saving: false,
  queue: { previous: null, next: null },
  labelsCache: null,
  readoutKey: "",
  revision: 0, // counts edits and loads: the timeline's static layer is redrawn on a change
  scales: {},
};

function data() {
  return state.data;
}

function frameUrl(index, kind) {
  return `/frame/${state.data.trial}/${index}.jpg?kind=${kind}`;
}

function nearestFrame(t) {
  const times = state.data.t_ns;
  let lo = 0;
  let hi = times.length - 1;
  while (lo < hi) {
    const mid = (lo + hi) >> 1;
    if (times[mid] < t) lo = mid + 1;
    else hi = mid;
  }
  if (lo > 0 && Math.abs(times[lo - 1] - t) <= Math.abs(times[lo] - t)) return lo - 1;
  return lo;
}

function firstFrameFrom(t) {
  // The first frame at or after t (the frame count when none).
  const times = state.data.t_ns;
  let lo = 0;
  let hi = times.length;
  while (lo < hi) {
    const mid = (lo + hi) >> 1;
    if (times[mid] < t) lo = mid + 1;
    else hi = mid;
  }
  return lo;
}

function classColour(label) {
  return state.palette.classes[String(label)] || "#999999";
}

function className(label) {
  return label >= 0 && label < state.data.classes.length ? state.data.classes[label] : "none";
}

function seconds(t) {
  return (t / 1e9).toFixed(3);
}

function signedMs(ns) {
  const ms = ns / 1e6;
  return `${ms >= 0 ? "+" : "−"}${Math.abs(ms).toFixed(0)} ms`;
}

// ---- camera frames: fetched, decoded off the main thread, kept near the cursor -----------

const frameCache = new Map(); // "rgb:12" -> {index, bitmap, promise}
const prefetch = { wanted: [], inflight: 0 };
const paintSeq = { rgb: 0, depth: 0 };

function frameEntry(index, kind) {
  const key = `${kind}:${index}`;
  let entry = frameCache.get(key);
  if (entry) return entry;
  entry = { index, bitmap: null, promise: null };
  entry.promise = fetch(frameUrl(index, kind), { headers: authHeaders() })
    .then(async (response) => {
      if (!response.ok) {
        const body = await response.json().catch(() => ({}));
        throw new Error(body.error || `HTTP ${response.status}`);
      }
      return createImageBitmap(await response.blob());
    })
    .then(
      (bitmap) => {
        entry.bitmap = bitmap;
        return bitmap;
      },
      (error) => {
        frameCache.delete(key); // asked again later, it is fetched again
        throw error;
      },
    );
  frameCache.set(key, entry);
  return entry;
}

function drawBitmap(kind, bitmap, index) {
  const canvas = document.getElementById(kind);
  if (canvas.width !== bitmap.width || canvas.height !== bitmap.height) {
    canvas.width = bitmap.width;
    canvas.height = bitmap.height;
  }
  canvas.getContext("2d").drawImage(bitmap, 0, 0);
  showImageState(kind, index, false);
}

function showImageState(kind, index, loading) {
  // While a frame is on its way the previous image stays, dimmed and said to be another frame:
  // never a picture that looks like the current frame and is not.
  const canvas = document.getElementById(kind);
  const caption = canvas.nextElementSibling;
  if (!caption.dataset.name) caption.dataset.name = caption.textContent;
  canvas.classList.toggle("loading", loading);
  const number = state.data.frame_index[index];
  caption.textContent = loading ? `${caption.dataset.name} · loading frame ${number}…` : `${caption.dataset.name} · frame ${number}`;
}

function paintFrame(index, pressedAt) {
  for (const kind of KINDS) {
    const seq = ++paintSeq[kind];
    const list = kind === "rgb" ? metrics.steps : metrics.depthSteps;
    const entry = frameEntry(index, kind);
    const shown = () => {
      if (pressedAt !== null) list.push(performance.now() - pressedAt);
    };
    if (entry.bitmap) {
      drawBitmap(kind, entry.bitmap, index);
      Promise.resolve().then(shown); // after the key's handler has drawn the timeline too
      continue;
    }
    showImageState(kind, index, true);
    entry.promise.then(
      (bitmap) => {
        if (seq !== paintSeq[kind]) return; // a newer frame was asked for meanwhile
        drawBitmap(kind, bitmap, index);
        document.getElementById("frame-error").textContent = "";
        shown();
      },
      (error) => {
        if (seq !== paintSeq[kind]) return;
        document.getElementById("frame-error").textContent =
          `frame ${state.data.frame_index[index]} (${kind}): ${error.message}`;
      },
    );
  }
}

function frameDecoded(index) {
  return KINDS.every((kind) => {
    const entry = frameCache.get(`${kind}:${index}`);
    return entry && entry.bitmap;
  });
}

function schedulePrefetch(center) {
  const count = state.data.t_ns.length;
  const wanted = [];
  for (let d = 1; d <= PREFETCH_FIRST; d++) wanted.push(center + d);
  if (!state.playing) for (let d = PREFETCH_BEHIND; d >= 1; d--) wanted.push(center - d);
  for (let d = PREFETCH_FIRST + 1; d <= PREFETCH_AHEAD; d++) wanted.push(center + d);
  prefetch.wanted = wanted.filter(
    (index) => index >= 0 && index < count && !KINDS.every((kind) => frameCache.has(`${kind}:${index}`)),
  );
  pumpPrefetch();
}

function pumpPrefetch() {
  while (prefetch.inflight < PREFETCH_INFLIGHT && prefetch.wanted.length) {
    const index = prefetch.wanted.shift();
    for (const kind of KINDS) {
      if (frameCache.has(`${kind}:${index}`)) continue;
      prefetch.inflight++;
      frameEntry(index, kind).promise.catch(() => {}).finally(() => {
        prefetch.inflight--;
        pumpPrefetch();
      });
    }
  }
}

function evictFrames() {
  if (frameCache.size <= 2 * KEEP_DECODED) return;
  const decoded = [...frameCache.entries()].filter(([, entry]) => entry.bitmap);
  decoded.sort((a, b) => Math.abs(b[1].index - state.frame) - Math.abs(a[1].index - state.frame));
  for (const [key, entry] of decoded.slice(0, frameCache.size - 2 * KEEP_DECODED)) {
    entry.bitmap.close();
    frameCache.delete(key);
  }
}

// ---- review page: frame and readout ------------------------------------------------------

function showFrame(index) {
  const count = state.data.t_ns.length;
  state.frame = Math.max(0, Math.min(count - 1, index));
  const pressed = state.keyAt;
  state.keyAt = null;
  paintFrame(state.frame, pressed);
  schedulePrefetch(state.frame);
  evictFrames();
  keepInView(state.data.t_ns[state.frame]);
  updateReadout();
  draw();
}

function finalLabels() {
  // The final labels as the corrections make them: frames between a transition's time in
  // labels.parquet and its time on the page take the label on the other side of it.
  if (state.labelsCache) return state.labelsCache;
  const labels = (state.data.labels.final || []).slice();
  const times = state.data.t_ns;
  for (const item of state.final) {
    if (item.t === item.applied) continue;
    const label = item.t < item.applied ? item.to_label : item.from_label;
    const lo = Math.min(item.t, item.applied);
    const hi = Math.max(item.t, item.applied);
    for (let i = firstFrameFrom(lo); i < times.length && times[i] < hi; i++) labels[i] = label;
  }
  state.labelsCache = labels;
  return labels;
}

function sourceTimes(k) {
  // The JOY, VEL and Xsens transitions that match final transition k: same classes, nearest
  // to its automatic time, closer to it than to its neighbours' automatic times.
  const item = state.final[k];
  const lo = k > 0 ? (state.final[k - 1].original + item.original) / 2 : -Infinity;
  const hi = k + 1 < state.final.length ? (state.final[k + 1].original + item.original) / 2 : Infinity;
  const found = [];
  for (const [stream, name] of [["joy", "JOY"], ["vel", "VEL"], ["xsens", "Xsens"]]) {
    let best = null;
    for (const source of state.data.transitions[stream] || []) {
      if (source.from_label !== item.from_label || source.to_label !== item.to_label) continue;
      if (source.t_ns <= lo || source.t_ns >= hi) continue;
      if (!best || Math.abs(source.t_ns - item.original) < Math.abs(best.t_ns - item.original)) best = source;
    }
    found.push({ name, t: best ? best.t_ns : null });
  }
  return found;
}

function cell(row, text, className) {
  const td = row.insertCell();
  td.textContent = text;
  if (className) td.className = className;
  return td;
}

function chip(row, label) {
  const td = row.insertCell();
  const swatch = document.createElement("span");
  swatch.className = "chip";
  swatch.style.background = classColour(label);
  td.append(swatch, ` ${className(label)}`);
}

function updateReadout() {
  const d = state.data;
  const t = d.t_ns[state.frame];
  document.getElementById("position").textContent =
    `frame ${d.frame_index[state.frame]} · ${seconds(t)} s`;
  const body = document.querySelector("#frame-labels tbody");
  body.replaceChildren();
  const edited = finalLabels()[state.frame];
  for (const [name, labels, value] of [
    ["JOY", d.labels.joy, null],
    ["VEL", d.labels.vel, null],
    ["Xsens", d.labels.xsens, null],
    ["final", d.labels.final, edited],
  ]) {
    if (!labels) continue;
    const row = body.insertRow();
    cell(row, name, "name");
    chip(row, value ?? labels[state.frame]);
    if (value !== null && value !== labels[state.frame]) cell(row, "edited (not in labels.parquet yet)", "muted");
  }
  const item = state.final[state.selected];
  document.getElementById("restore").disabled = !item || item.t === item.original;
  const key = `${state.selected}|${state.revision}`;
  if (key === state.readoutKey) return; // the selected transition's table is as it was
  state.readoutKey = key;
  const box = document.getElementById("selected");
  box.replaceChildren();
  if (!item) {
    box.textContent = "no final transition";
    return;
  }
  const title = document.createElement("div");
  title.className = "title";
  title.textContent = `transition ${item.index} · ${className(item.from_label)} → ` +
    `${className(item.to_label)} · origin ${item.origin || "?"}`;
  const table = document.createElement("table");
  const rows = [
    ["boundary", `${seconds(item.t)} s`, `frame ${d.frame_index[nearestFrame(item.t)]}`],
    ["automatic", `${seconds(item.original)} s`,
      item.t === item.original ? "not moved" : `moved ${signedMs(item.t - item.original)}`],
  ];
  if (item.band) {
    rows.push(["95 % band", `${seconds(item.band[0])}–${seconds(item.band[1])} s`,
      `${((item.band[1] - item.band[0]) / 1e6).toFixed(0)} ms wide`]);
  }
  for (const source of sourceTimes(state.selected)) {
    rows.push(source.t === null
      ? [source.name, "—", "no matching transition"]
      : [source.name, `${seconds(source.t)} s`, `${signedMs(source.t - item.t)} from the boundary`]);
  }
  for (const values of rows) {
    const row = table.insertRow();
    values.forEach((value, i) => cell(row, value, i === 0 ? "name" : ""));
  }
  box.append(title, table);
}

// ---- review page: the timeline -----------------------------------------------------------

const TRACKS = [
  { key: "joy", name: "JOY", kind: "labels", height: 16 },
  { key: "vel", name: "VEL", kind: "labels", height: 16 },
  { key: "xsens", name: "Xsens", kind: "labels", height: 16 },
  { key: "final", name: "final", kind: "labels", height: 26 },
  { key: "contacts", name: "contacts", kind: "contacts", height: 36 },
  { key: "v", name: "v (m/s)", kind: "signal", height: 64 },
  { key: "w", name: "w (rad/s)", kind: "signal", height: 84 },
];
const CONTACTS = ["lh", "lt", "rh", "rt"];

function fullView() {
  const times = state.data.t_ns;
  return { t0: times[0], t1: times[times.length - 1] + state.period };
}

function layout(canvas) {
  // Geometry in CSS pixels: rows from the top, x(t)/t(x) for the view, fullX/fullT for the
  // overview strip (the whole trial).
  const width = canvas.clientWidth || 800;
  const left = 96;
  const right = width - 12;
  const plotWidth = Math.max(1, right - left);
  let y = 4;
  const overview = { y, h: 12 };
  y += overview.h + 4;
  const handles = { y, h: 16 };
  y += handles.h;
  const tracks = TRACKS.map((track) => {
    const row = { ...track, y, h: track.height };
    y += track.height + 3;
    return row;
  });
  const tracksTop = tracks[0].y;
  const tracksBottom = y - 3;
  const axis = { y: tracksBottom + 1, h: 32 };
  const view = state.view;
  const span = view.t1 - view.t0;
  const full = fullView();
  const fullSpan = full.t1 - full.t0;
  return {
    width, height: axis.y + axis.h, left, right, plotWidth, overview, handles, tracks,
    tracksTop, tracksBottom, axis,
    x: (t) => left + ((t - view.t0) / span) * plotWidth,
    t: (x) => view.t0 + ((x - left) / plotWidth) * span,
    fullX: (t) => left + ((t - full.t0) / fullSpan) * plotWidth,
    fullT: (x) => full.t0 + ((x - left) / plotWidth) * fullSpan,
  };
}

function visibleFrames() {
  const count = state.data.t_ns.length;
  return [Math.max(0, firstFrameFrom(state.view.t0) - 1), Math.min(count - 1, firstFrameFrom(state.view.t1))];
}

function frameEnd(i) {
  const times = state.data.t_ns;
  return i + 1 < times.length ? times[i + 1] : times[times.length - 1] + state.period;
}

function drawRuns(ctx, x, y, h, labels, lo, hi, named, bounds) {
  // Runs of equal labels as bars; their class name inside the visible part where there is room.
  const times = state.data.t_ns;
  let start = lo;
  for (let i = lo + 1; i <= hi + 1; i++) {
    if (i <= hi && labels[i] === labels[start]) continue;
    const x0 = x(times[start]);
    const x1 = x(frameEnd(i - 1));
    ctx.fillStyle = classColour(labels[start]);
    ctx.fillRect(x0, y, Math.max(1, x1 - x0), h);
    const shownWidth = named ? Math.min(x1, bounds[1]) - Math.max(x0, bounds[0]) : 0;
    if (shownWidth > 44 && h >= 14) {
      ctx.fillStyle = labels[start] >= 0 ? "#ffffff" : "#444444";
      ctx.textAlign = "center";
      ctx.fillText(className(labels[start]), (Math.min(x1, bounds[1]) + Math.max(x0, bounds[0])) / 2, y + h / 2 + 4);
      ctx.textAlign = "left";
    }
    start = i;
  }
}

function signalSeries(key) {
  const signals = state.data.signals;
  const traces = state.palette.traces;
  const series = key === "v"
    ? [
      { values: signals.v_ref, colour: traces.v, dash: [], label: "v ref" },
      { values: signals.v_odom, colour: traces.v, dash: [4, 3], label: "v odom" },
    ]
    : [
      { values: signals.w_ref, colour: traces.w, dash: [], label: "w ref" },
      { values: signals.w_odom, colour: traces.w, dash: [4, 3], label: "w odom" },
      { values: state.data.yaw_rate, colour: traces.yaw_rate, dash: [], label: "pelvis yaw rate" },
    ];
  return series.filter((s) => s.values && s.values.length);
}

function signalScale(key) {
  // One scale per row for the whole trial, so zooming and panning never rescale it.
  if (!state.scales[key]) {
    let lo = 0;
    let hi = 0;
    for (const s of signalSeries(key)) {
      for (const v of s.values) {
        if (v === null) continue;
        if (v < lo) lo = v;
        if (v > hi) hi = v;
      }
    }
    if (hi - lo < 1e-6) hi = lo + 1;
    const pad = (hi - lo) * 0.06;
    state.scales[key] = { lo: lo - pad, hi: hi + pad };
  }
  return state.scales[key];
}

function drawSignalRow(ctx, geo, row, lo, hi) {
  const times = state.data.t_ns;
  const scale = signalScale(row.key);
  const y = (v) => row.y + row.h - ((v - scale.lo) / (scale.hi - scale.lo)) * row.h;
  ctx.fillStyle = "#fbfbfb";
  ctx.fillRect(geo.left, row.y, geo.plotWidth, row.h);
  ctx.strokeStyle = "#cccccc";
  ctx.lineWidth = 1;
  ctx.beginPath();
  ctx.moveTo(geo.left, Math.round(y(0)) + 0.5);
  ctx.lineTo(geo.right, Math.round(y(0)) + 0.5);
  ctx.stroke();
  const series = signalSeries(row.key);
  for (const s of series) {
    ctx.strokeStyle = s.colour || "#333333";
    ctx.lineWidth = s.dash.length ? 1 : 1.4;
    ctx.setLineDash(s.dash);
    ctx.beginPath();
    let drawing = false;
    for (let i = lo; i <= hi; i++) {
      const v = s.values[i];
      if (v === null || v === undefined) {
        drawing = false;
        continue;
      }
      const px = geo.x(times[i]);
      if (drawing) ctx.lineTo(px, y(v));
      else ctx.moveTo(px, y(v));
      drawing = true;
    }
    ctx.stroke();
  }
  ctx.setLineDash([]);
  // The trace legend, top left inside the row.
  let x = geo.left + 6;
  ctx.font = "10px system-ui, sans-serif";
  for (const s of series) {
    const width = ctx.measureText(s.label).width + 26;
    ctx.fillStyle = "rgba(255, 255, 255, 0.85)";
    ctx.fillRect(x - 2, row.y + 1, width, 13);
    ctx.strokeStyle = s.colour || "#333333";
    ctx.lineWidth = 1.6;
    ctx.setLineDash(s.dash);
    ctx.beginPath();
    ctx.moveTo(x, row.y + 8);
    ctx.lineTo(x + 18, row.y + 8);
    ctx.stroke();
    ctx.setLineDash([]);
    ctx.fillStyle = "#222222";
    ctx.fillText(s.label, x + 21, row.y + 11);
    x += width + 8;
  }
  ctx.font = "11px system-ui, sans-serif";
}

function drawContactsRow(ctx, geo, row, lo, hi) {
  const contacts = state.data.contacts;
  const times = state.data.t_ns;
  const sub = row.h / CONTACTS.length;
  CONTACTS.forEach((name, k) => {
    const values = contacts[name];
    if (!values) return;
    const y = row.y + k * sub + 1;
    let start = lo;
    for (let i = lo + 1; i <= hi + 1; i++) {
      if (i <= hi && values[i] === values[start]) continue;
      if (values[start] === 1 || values[start] === -1) {
        const x0 = geo.x(times[start]);
        // On the ground: the contact colour; unknown (-1): the dropout colour, light.
        ctx.fillStyle = values[start] === 1 ? state.palette.contact : `${state.palette.dropout}59`;
        ctx.fillRect(x0, y, Math.max(1, geo.x(frameEnd(i - 1)) - x0), sub - 2);
      }
      start = i;
    }
  });
}

function niceStep(minSeconds) {
  for (const step of [0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1, 2, 5, 10, 15, 30, 60, 120, 300]) {
    if (step >= minSeconds) return step;
  }
  return 600;
}

function drawAxis(ctx, geo, lo, hi) {
  const axis = geo.axis;
  const span = state.view.t1 - state.view.t0;
  const pxPerSecond = geo.plotWidth / (span / 1e9);
  const step = niceStep(90 / pxPerSecond);
  const decimals = Math.max(0, Math.ceil(-Math.log10(step) - 1e-9));
  ctx.strokeStyle = "#666666";
  ctx.fillStyle = "#333333";
  ctx.lineWidth = 1;
  ctx.beginPath();
  ctx.moveTo(geo.left, axis.y + 0.5);
  ctx.lineTo(geo.right, axis.y + 0.5);
  ctx.stroke();
  ctx.textAlign = "center";
  const first = Math.ceil(state.view.t0 / 1e9 / step);
  for (let n = first; n * step * 1e9 <= state.view.t1; n++) {
    const x = Math.round(geo.x(n * step * 1e9)) + 0.5;
    if (x < geo.left || x > geo.right) continue;
    ctx.beginPath();
    ctx.moveTo(x, axis.y);
    ctx.lineTo(x, axis.y + 6);
    ctx.stroke();
    ctx.fillText(`${(n * step).toFixed(decimals)} s`, x, axis.y + 17);
  }
  // Camera frames: a tick each once they are apart, their numbers where there is room.
  const pxPerFrame = geo.plotWidth / (span / state.period);
  if (pxPerFrame >= 5) {
    const labelEvery = [1, 2, 5, 10, 20, 50].find((k) => k * pxPerFrame >= 34) || 100;
    ctx.fillStyle = "#777777";
    ctx.strokeStyle = "#999999";
    for (let i = lo; i <= hi; i++) {
      const x = Math.round(geo.x(state.data.t_ns[i])) + 0.5;
      if (x < geo.left || x > geo.right) continue;
      ctx.beginPath();
      ctx.moveTo(x, axis.y);
      ctx.lineTo(x, axis.y + 3);
      ctx.stroke();
      const number = state.data.frame_index[i];
      if (number % labelEvery === 0) ctx.fillText(String(number), x, axis.y + 29);
    }
    ctx.textAlign = "left";
    ctx.fillText("frame", 4, axis.y + 29);
  }
  ctx.textAlign = "left";
  ctx.fillStyle = "#333333";
  ctx.fillText("time", 4, axis.y + 17);
}

function bandRect(geo, band) {
  const x0 = geo.x(band[0]);
  const x1 = geo.x(band[1]);
  const width = Math.max(MIN_BAND_PX, x1 - x0);
  return [(x0 + x1) / 2 - width / 2, width];
}

function drawTransitions(ctx, geo) {
  const finalRow = geo.tracks.find((row) => row.key === "final");
  const top = geo.tracksTop;
  const bottom = geo.tracksBottom;
  // Bands first, under every boundary: faint over all rows, plain over the final row.
  for (const item of state.final) {
    if (!item.band) continue;
    const [x, width] = bandRect(geo, item.band);
    ctx.fillStyle = `${state.palette.band}40`;
    ctx.fillRect(x, top, width, bottom - top);
    ctx.fillStyle = `${state.palette.band}a0`;
    ctx.fillRect(x, finalRow.y, width, finalRow.h);
    ctx.strokeStyle = "#666666";
    ctx.lineWidth = 1;
    ctx.strokeRect(Math.round(x) + 0.5, finalRow.y + 0.5, Math.max(1, Math.round(width) - 1), finalRow.h - 1);
  }
  state.final.forEach((item, k) => {
    const dragging = state.pointer && state.pointer.mode === "boundary" && state.pointer.moved && state.pointer.k === k;
    const t = dragging ? state.pointer.t : item.t;
    const selected = k === state.selected;
    if (t !== item.original) {
      // The automatic time stays visible, dashed, while the boundary is elsewhere.
      const xo = Math.round(geo.x(item.original)) + 0.5;
      ctx.strokeStyle = BOUNDARY_COLOUR;
      ctx.lineWidth = 1;
      ctx.setLineDash([3, 3]);
      ctx.beginPath();
      ctx.moveTo(xo, top);
      ctx.lineTo(xo, bottom);
      ctx.stroke();
      ctx.setLineDash([]);
    }
    const x = Math.round(geo.x(t)) + 0.5;
    ctx.strokeStyle = selected ? SELECTED_COLOUR : BOUNDARY_COLOUR;
    ctx.lineWidth = selected ? 2.5 : 1;
    ctx.beginPath();
    ctx.moveTo(x, geo.handles.y + 10);
    ctx.lineTo(x, bottom);
    ctx.stroke();
    // Handle: a triangle with the transition's index, grabbed to drag.
    ctx.fillStyle = selected ? SELECTED_COLOUR : t !== item.original ? "#333333" : "#888888";
    ctx.beginPath();
    ctx.moveTo(x - 6, geo.handles.y + 2);
    ctx.lineTo(x + 6, geo.handles.y + 2);
    ctx.lineTo(x, geo.handles.y + 11);
    ctx.closePath();
    ctx.fill();
    ctx.font = selected ? "bold 11px system-ui, sans-serif" : "11px system-ui, sans-serif";
    ctx.fillText(String(item.index), x + 7, geo.handles.y + 11);
    ctx.font = "11px system-ui, sans-serif";
    if (dragging) {
      const text = `frame ${state.data.frame_index[nearestFrame(t)]} · ${signedMs(t - item.original)}`;
      const width = ctx.measureText(text).width + 8;
      ctx.fillStyle = "rgba(0, 0, 0, 0.8)";
      ctx.fillRect(x + 4, finalRow.y + 2, width, 16);
      ctx.fillStyle = "#ffffff";
      ctx.fillText(text, x + 8, finalRow.y + 14);
    }
  });
  ctx.lineWidth = 1;
}

function drawFrameGrid(ctx, geo, lo, hi) {
  // Zoomed in far enough, each camera frame is a cell of the label rows: a drag lands on one.
  const pxPerFrame = geo.plotWidth / ((state.view.t1 - state.view.t0) / state.period);
  if (pxPerFrame < 8) return;
  const rows = geo.tracks.filter((row) => row.kind === "labels");
  const top = rows[0].y;
  const bottom = rows[rows.length - 1].y + rows[rows.length - 1].h;
  ctx.strokeStyle = "rgba(255, 255, 255, 0.7)";
  ctx.lineWidth = 1;
  ctx.beginPath();
  for (let i = lo; i <= hi; i++) {
    const x = Math.round(geo.x(state.data.t_ns[i])) + 0.5;
    ctx.moveTo(x, top);
    ctx.lineTo(x, bottom);
  }
  ctx.stroke();
}

function drawOverview(ctx, geo) {
  const o = geo.overview;
  const labels = finalLabels();
  drawRuns(ctx, geo.fullX, o.y, o.h, labels, 0, labels.length - 1, false, null);
  const x0 = geo.fullX(state.view.t0);
  const x1 = geo.fullX(state.view.t1);
  ctx.fillStyle = "rgba(255, 255, 255, 0.6)"; // dim what the timeline does not show
  ctx.fillRect(geo.left, o.y, Math.max(0, x0 - geo.left), o.h);
  ctx.fillRect(x1, o.y, Math.max(0, geo.right - x1), o.h);
  ctx.strokeStyle = "#000000";
  ctx.lineWidth = 1.5;
  ctx.strokeRect(x0, o.y - 1, Math.max(2, x1 - x0), o.h + 2);
  ctx.lineWidth = 1;
}

const staticLayer = { canvas: null, key: "" };

function draw() {
  // The timeline is drawn in two layers: everything but the cursor into an offscreen canvas,
  // redrawn only when the view, the edits, the selection or a drag change; on top, the cursor.
  // Stepping through frames then costs a copy and two lines.
  if (!state.data) return;
  const canvas = document.getElementById("timeline");
  const geo = layout(canvas);
  const ratio = window.devicePixelRatio || 1;
  if (canvas.style.height !== `${geo.height}px`) canvas.style.height = `${geo.height}px`;
  const width = Math.round(geo.width * ratio);
  const height = Math.round(geo.height * ratio);
  if (canvas.width !== width || canvas.height !== height) {
    canvas.width = width;
    canvas.height = height;
  }
  if (!staticLayer.canvas) staticLayer.canvas = document.createElement("canvas");
  const layer = staticLayer.canvas;
  const press = state.pointer;
  const dragKey = press && press.mode === "boundary" && press.moved ? `${press.k}@${press.t}` : "";
  const key = [width, height, ratio, state.view.t0, state.view.t1, state.revision, state.selected, dragKey].join("|");
  if (staticLayer.key !== key) {
    layer.width = width;
    layer.height = height;
    const layerCtx = layer.getContext("2d");
    layerCtx.setTransform(ratio, 0, 0, ratio, 0, 0);
    drawStatic(layerCtx, geo);
    staticLayer.key = key;
  }
  const ctx = canvas.getContext("2d");
  ctx.setTransform(1, 0, 0, 1, 0, 0);
  ctx.clearRect(0, 0, width, height);
  ctx.drawImage(layer, 0, 0);
  ctx.setTransform(ratio, 0, 0, ratio, 0, 0);
  const t = state.data.t_ns[state.frame];
  ctx.fillStyle = CURSOR_COLOUR;
  const overviewX = geo.fullX(t);
  ctx.fillRect(overviewX - 1, geo.overview.y - 2, 2, geo.overview.h + 4);
  const x = geo.x(t);
  if (x >= geo.left && x <= geo.right + 1) {
    ctx.strokeStyle = CURSOR_COLOUR;
    ctx.lineWidth = 1.5;
    ctx.beginPath();
    ctx.moveTo(Math.round(x) + 0.5, geo.handles.y);
    ctx.lineTo(Math.round(x) + 0.5, geo.axis.y + 6);
    ctx.stroke();
    ctx.lineWidth = 1;
    // The current frame's number on the axis, over the frame numbers there.
    ctx.font = "bold 11px system-ui, sans-serif";
    const text = String(state.data.frame_index[state.frame]);
    const width = ctx.measureText(text).width + 8;
    const left = Math.max(geo.left, Math.min(geo.right - width, x - width / 2));
    ctx.fillRect(left, geo.axis.y + 20, width, 13);
    ctx.fillStyle = "#ffffff";
    ctx.fillText(text, left + 4, geo.axis.y + 31);
    ctx.font = "11px system-ui, sans-serif";
  }
}

function drawStatic(ctx, geo) {
  ctx.clearRect(0, 0, geo.width, geo.height);
  ctx.font = "11px system-ui, sans-serif";
  ctx.textAlign = "left";
  drawOverview(ctx, geo);
  const [lo, hi] = visibleFrames();
  ctx.save();
  ctx.beginPath();
  ctx.rect(geo.left, geo.handles.y, geo.plotWidth + 1, geo.height - geo.handles.y);
  ctx.clip();
  const labels = { ...state.data.labels, final: finalLabels() };
  for (const row of geo.tracks) {
    if (row.kind === "labels") {
      if (labels[row.key]) drawRuns(ctx, geo.x, row.y, row.h, labels[row.key], lo, hi, true, [geo.left, geo.right]);
    } else if (row.kind === "contacts") {
      drawContactsRow(ctx, geo, row, lo, hi);
    } else {
      drawSignalRow(ctx, geo, row, lo, hi);
    }
  }
  drawFrameGrid(ctx, geo, lo, hi);
  drawTransitions(ctx, geo);
  drawAxis(ctx, geo, lo, hi);
  ctx.restore();
  // Row names in the gutter, signal scales beside them.
  ctx.fillStyle = "#222222";
  ctx.fillText("overview", 4, geo.overview.y + 10);
  for (const row of geo.tracks) {
    ctx.fillStyle = "#222222";
    ctx.font = row.key === "final" ? "bold 12px system-ui, sans-serif" : "11px system-ui, sans-serif";
    ctx.fillText(row.name, 4, row.y + Math.min(row.h / 2 + 4, 13));
    ctx.font = "10px system-ui, sans-serif";
    ctx.fillStyle = "#666666";
    if (row.kind === "contacts") {
      CONTACTS.forEach((name, k) => {
        ctx.textAlign = "right";
        ctx.fillText(name, geo.left - 4, row.y + (k + 0.5) * (row.h / CONTACTS.length) + 3);
        ctx.textAlign = "left";
      });
    } else if (row.kind === "signal") {
      const scale = signalScale(row.key);
      ctx.textAlign = "right";
      ctx.fillText(scale.hi.toFixed(2), geo.left - 4, row.y + 9);
      ctx.fillText(scale.lo.toFixed(2), geo.left - 4, row.y + row.h - 1);
      ctx.textAlign = "left";
    }
  }
  ctx.font = "11px system-ui, sans-serif";
}

// ---- review page: zoom and pan -----------------------------------------------------------

function minSpan() {
  const geo = layout(document.getElementById("timeline"));
  return (geo.plotWidth / MAX_PX_PER_FRAME) * state.period;
}

function setView(t0, span, redraw = true) {
  const full = fullView();
  const width = Math.max(minSpan(), Math.min(full.t1 - full.t0, span));
  const start = Math.max(full.t0, Math.min(full.t1 - width, t0));
  state.view = { t0: start, t1: start + width };
  if (redraw) draw();
}

function zoomAround(factor, anchor) {
  const view = state.view;
  const span = view.t1 - view.t0;
  const full = fullView();
  const width = Math.max(minSpan(), Math.min(full.t1 - full.t0, span * factor));
  const ratio = (anchor - view.t0) / span;
  setView(anchor - ratio * width, width);
}

function zoomToFrames() {
  const geo = layout(document.getElementById("timeline"));
  const width = (geo.plotWidth / FRAME_ZOOM_PX) * state.period;
  setView(state.data.t_ns[state.frame] - width / 2, width);
}

function pan(pixels) {
  const geo = layout(document.getElementById("timeline"));
  const span = state.view.t1 - state.view.t0;
  setView(state.view.t0 + (pixels / geo.plotWidth) * span, span);
}

function keepInView(t) {
  const view = state.view;
  const span = view.t1 - view.t0;
  if (t < view.t0) setView(t - 0.9 * span, span, false);
  else if (t >= view.t1) setView(t - 0.1 * span, span, false);
}

// ---- review page: edits, undo, the unsaved-changes guard ---------------------------------

function snapshot() {
  return {
    times: state.final.map((item) => item.t),
    corrections: structuredClone(state.corrections),
  };
}

function restoreSnapshot(snap) {
  snap.times.forEach((t, k) => {
    state.final[k].t = t;
  });
  state.corrections = structuredClone(snap.corrections);
}

function recordCorrection(item, before, t) {
  // Keep this transition's unsaved correction in step with its new time `t` (relative ns; it
  // was at `before`). The correction starts where the last save left the transition; a move
  // back there leaves no correction. The saved history (state.saved) is never changed here.
  const t0 = BigInt(state.data.t0_ns);
  const existing = state.corrections.get(item.index);
  const noteField = document.getElementById("change-note");
  const previous = existing ? existing.previous_t_ns : t0 + BigInt(before);
  const tNs = t0 + BigInt(t);
  if (tNs === previous) {
    state.corrections.delete(item.index);
  } else {
    state.corrections.set(item.index, {
      index: item.index,
      from_label: item.from_label,
      to_label: item.to_label,
      t_ns: tNs,
      previous_t_ns: previous,
      author: state.data.author,
      at: new Date().toISOString(),
      note: noteField.value || (existing ? existing.note : ""),
    });
  }
  noteField.value = "";
}

function correctionNote(index) {
  const correction = state.corrections.get(index);
  return correction ? correction.note : "";
}

function changed() {
  // After any edit: labels, the corrections list, buttons, the timeline.
  state.labelsCache = null;
  state.revision++;
  showReviewState();
  updateHistoryButtons();
  updateDirty();
  updateReadout();
  draw();
}

function setTransitionTime(k, t, what) {
  // Returns "moved", "same" (already there) or "refused" (it would pass a neighbour).
  const item = state.final[k];
  if (!item) return "refused";
  if (t === item.t) return "same";
  const before = state.final[k - 1];
  const after = state.final[k + 1];
  if ((before && t <= before.t) || (after && t >= after.t)) {
    showMessage(`transition ${item.index} must stay between its neighbours`, true);
    return "refused";
  }
  const snap = snapshot();
  const was = item.t;
  item.t = t;
  recordCorrection(item, was, t);
  state.undo.push({ before: snap, after: snapshot(), move: { index: item.index, t } });
  state.redo = [];
  if (what) showMessage(`transition ${item.index} ${what} (not saved)`);
  changed();
  return "moved";
}

function moveTransition(k, frame) {
  const item = state.final[k];
  if (!item) return;
  const result = setTransitionTime(k, state.data.t_ns[frame], `moved to frame ${state.data.frame_index[frame]}`);
  if (result === "same") showMessage(`transition ${item.index} is already at frame ${state.data.frame_index[frame]}`);
}

function restoreAutomatic() {
  const item = state.final[state.selected];
  if (!item) return;
  if (item.t === item.original) return showMessage(`transition ${item.index} is at its automatic time`);
  setTransitionTime(state.selected, item.original, `back at its automatic time ${seconds(item.original)} s`);
}

function undo() {
  const entry = state.undo.pop();
  if (!entry) return showMessage("nothing to undo (saved moves stay; move them again or restore the automatic time)");
  restoreSnapshot(entry.before);
  state.redo.push(entry);
  showMessage(`undid the move of transition ${entry.move.index}`);
  changed();
}

function redo() {
  const entry = state.redo.pop();
  if (!entry) return showMessage("nothing to redo");
  restoreSnapshot(entry.after);
  state.undo.push(entry);
  showMessage(`redid the move of transition ${entry.move.index}`);
  changed();
}

function updateHistoryButtons() {
  document.getElementById("undo").disabled = state.undo.length === 0;
  document.getElementById("redo").disabled = state.redo.length === 0;
}

function trialNoteValue() {
  return document.getElementById("trial-note").value;
}

function isDirty() {
  return state.data !== null && reviewJson() !== state.savedJson;
}

function unsavedSummary() {
  const parts = [];
  if (state.undo.length) parts.push(`${state.undo.length} move${state.undo.length > 1 ? "s" : ""}`);
  if (state.status !== state.base.status) parts.push(`the status (${state.status})`);
  if (trialNoteValue() !== state.base.note) parts.push("the trial note");
  return parts.length ? parts.join(", ") : "edits";
}

function updateDirty() {
  const dirty = isDirty();
  const badge = document.getElementById("dirty");
  badge.hidden = !dirty;
  badge.textContent = dirty ? `unsaved: ${unsavedSummary()}` : "";
  document.title = `${dirty ? "● " : ""}${state.data ? state.data.trial : ""} · walkit-data review`;
}

function markSaved() {
  state.savedJson = reviewJson();
  state.base = { status: state.status, note: trialNoteValue() };
  state.undo = [];
  state.redo = [];
  document.getElementById("reload-keep").hidden = true;
  updateHistoryButtons();
  updateDirty();
}

function navigateTo(url) {
  if (isDirty() && !window.confirm(`Unsaved: ${unsavedSummary()}. Leave this trial and lose them?`)) return;
  state.leaving = true; // the page asked already: no second question from beforeunload
  location.href = url;
}

function setStatus(status) {
  state.status = status;
  showReviewState();
  updateDirty();
}

// ---- review page: saving -----------------------------------------------------------------

function showReviewState() {
  const status = document.getElementById("status");
  status.textContent = `${state.status} · v${state.version}`;
  status.className = `status ${state.status}`;
  const list = document.getElementById("changes");
  list.replaceChildren();
  const describe = (c) => {
    const moved = Number(c.t_ns - c.previous_t_ns) / 1e6;
    return `transition ${c.index} (${data().classes[c.from_label]}→` +
      `${data().classes[c.to_label]}) moved ${moved.toFixed(0)} ms by ${c.author}`;
  };
  for (const correction of state.saved) { // the saved history, read-only
    const entry = document.createElement("li");
    entry.className = "saved";
    entry.textContent = `${describe(correction)} (saved${correction.note ? `: ${correction.note}` : ""})`;
    list.append(entry);
  }
  for (const item of state.final) {
    const correction = state.corrections.get(item.index);
    if (!correction) continue;
    const entry = document.createElement("li");
    entry.textContent = `${describe(correction)}: `;
    const note = document.createElement("input");
    note.value = correction.note;
    note.size = 40;
    note.addEventListener("input", () => {
      correction.note = note.value;
      updateDirty();
    });
    entry.append(note);
    list.append(entry);
  }
}

function reviewJson() {
  // review.json's schema with int64 times written as JSON integers, not JavaScript numbers:
  // the saved history unchanged, then the new corrections (one moved back where it was is none).
  const pending = [...state.corrections.values()]
    .filter((c) => c.t_ns !== c.previous_t_ns)
    .sort((a, b) => a.index - b.index);
  const corrections = [...state.saved, ...pending];
  const text = JSON.stringify({
    schema_version: 1,
    status: state.status,
    note: document.getElementById("trial-note").value,
    corrections: corrections.map((c) => ({ ...c, t_ns: `#${c.t_ns}#`, previous_t_ns: `#${c.previous_t_ns}#` })),
    version: state.version,
  });
  return text.replace(/"#(-?\d+)#"/g, "$1");
}

function parseCorrections(list) {
  return list.map((c) => ({ ...c, t_ns: BigInt(c.t_ns), previous_t_ns: BigInt(c.previous_t_ns) }));
}

async function save() {
  const headers = { "Content-Type": "application/json", "X-Walkit-Token": token() };
  let response;
  let body;
  try {
    response = await fetch(`/review/${state.data.trial}`, {
      method: "POST", headers, body: reviewJson(),
    });
    body = await response.json().catch(() => ({ error: `HTTP ${response.status} ${response.statusText}` }));
  } catch (error) {
    return saveFailed(`not saved: the server does not answer (${error.message})`, 0);
  }
  if (!response.ok) return saveFailed(`not saved: ${body.error}`, response.status);
  state.version = body.version;
  state.saved = parseCorrections(body.corrections);
  state.corrections.clear();
  showMessage(`saved review.json (version ${body.version})`);
  showReviewState();
}

function saveFailed(text, status) {
  // Nothing of the pending edits is dropped: they stay on the page, still unsaved.
  const stale = status === 409;
  showMessage(`${text}${stale ? " — another tab or person saved first." : ""} Your edits are kept, unsaved.`, true);
  document.getElementById("reload-keep").hidden = !stale;
  updateDirty();
}

async function saveReview() {
  if (state.saving) return;
  state.saving = true;
  const version = state.version;
  const button = document.getElementById("save");
  button.disabled = true;
  try {
    await save();
  } catch (error) {
    saveFailed(`not saved: ${error.message}`, 0);
  } finally {
    state.saving = false;
    button.disabled = false;
  }
  if (state.version !== version) markSaved();
}

async function reloadKeepingEdits() {
  // The review as saved elsewhere, then this tab's unsaved moves, status and note on top.
  const moves = state.undo.map((entry) => ({ ...entry.move, note: correctionNote(entry.move.index) }));
  const status = state.status !== state.base.status ? state.status : null;
  const note = trialNoteValue() !== state.base.note ? trialNoteValue() : null;
  let body;
  try {
    body = await getJson(`/api/trial/${state.data.trial}`);
  } catch (error) {
    return showMessage(`cannot reload: ${error.message}. Your edits are kept, unsaved.`, true);
  }
  applyTrial(body);
  const noteField = document.getElementById("change-note");
  const refused = [];
  for (const move of moves) {
    const k = state.final.findIndex((item) => item.index === move.index);
    noteField.value = move.note;
    if (k < 0 || setTransitionTime(k, move.t, null) === "refused") refused.push(move.index);
  }
  noteField.value = "";
  if (status !== null) state.status = status;
  if (note !== null) document.getElementById("trial-note").value = note;
  document.getElementById("reload-keep").hidden = true;
  changed();
  const kept = moves.length - refused.length;
  showMessage(`loaded version ${state.version} as saved elsewhere and re-applied ${kept} of your ` +
    `${moves.length} move(s)${refused.length ? ` (not: transition ${refused.join(", ")})` : ""}` +
    `${status !== null ? `, status ${status}` : ""}${note !== null ? ", your trial note" : ""}: ` +
    "check, then Save", refused.length > 0);
}

// ---- review page: playback ---------------------------------------------------------------

function togglePlay() {
  const button = document.getElementById("play");
  if (state.playing !== null) {
    cancelAnimationFrame(state.playing.request);
    const p = state.playing;
    metrics.playback = { frames: p.shown, ms: performance.now() - p.started, stalls: p.stalls, speed: p.speed };
    state.playing = null;
    button.textContent = "▶ play";
    return;
  }
  if (state.frame + 1 >= state.data.t_ns.length) showFrame(0);
  const now = performance.now();
  state.playing = {
    started: now, clock: now, last: now, t: state.data.t_ns[state.frame],
    speed: state.speed, shown: 0, stalls: 0, waiting: false, request: 0,
  };
  button.textContent = "❚❚ pause";
  schedulePrefetch(state.frame);
  state.playing.request = requestAnimationFrame(playTick);
}

function playTick(now) {
  // Video time runs at the chosen speed; when the next frame is not decoded yet the clock waits
  // for it (playback slows down rather than skipping frames).
  const p = state.playing;
  if (!p) return;
  const times = state.data.t_ns;
  const next = state.frame + 1;
  if (next >= times.length) return togglePlay();
  p.t += (now - p.last) * 1e6 * p.speed;
  p.last = now;
  if (p.t >= times[next]) {
    let target = next;
    while (target + 1 < times.length && times[target + 1] <= p.t && frameDecoded(target + 1)) target++;
    if (frameDecoded(target)) {
      showFrame(target);
      p.shown++;
      p.waiting = false;
    } else {
      p.t = times[next]; // wait here
      if (!p.waiting) p.stalls++;
      p.waiting = true;
      frameEntry(next, "rgb");
      frameEntry(next, "depth");
    }
  }
  p.request = requestAnimationFrame(playTick);
}

function setSpeed(speed) {
  state.speed = speed;
  document.getElementById("speed").value = String(speed);
  if (state.playing) state.playing.speed = speed;
}

// ---- review page: keys and mouse ---------------------------------------------------------

function selectTransition(step) {
  // On the selected transition's frame, [ and ] step to its neighbour; elsewhere, to the
  // nearest transition before / after the cursor. Every transition is reached in order.
  const count = state.final.length;
  if (!count) return;
  const frameOf = (item) => nearestFrame(item.t);
  const current = state.final[state.selected];
  let k;
  if (current && frameOf(current) === state.frame) {
    k = Math.max(0, Math.min(count - 1, state.selected + step));
    if (k === state.selected) showMessage(step > 0 ? "this is the last transition" : "this is the first transition");
  } else if (step > 0) {
    k = state.final.findIndex((item) => frameOf(item) > state.frame);
    if (k < 0) k = count - 1;
  } else {
    k = 0;
    for (let i = count - 1; i >= 0; i--) {
      if (frameOf(state.final[i]) < state.frame) {
        k = i;
        break;
      }
    }
  }
  state.selected = k;
  showFrame(frameOf(state.final[k]));
}

function goToFrame(text) {
  const value = text.trim();
  const d = state.data;
  if (/^-?\d+(\.\d+)?\s*s$/.test(value)) return showFrame(nearestFrame(parseFloat(value) * 1e9));
  if (!/^\d+$/.test(value)) return showMessage(`go to: "${value}" is neither a frame number nor a time like 12.5s`, true);
  const number = parseInt(value, 10);
  let row = d.frame_index.findIndex((n) => n >= number);
  if (row < 0) row = d.frame_index.length - 1;
  if (d.frame_index[row] !== number) showMessage(`no frame ${number}; showing frame ${d.frame_index[row]}`);
  showFrame(row);
}

function onKey(event) {
  const target = event.target;
  if (target instanceof HTMLInputElement || target instanceof HTMLSelectElement || target instanceof HTMLTextAreaElement) {
    if (event.key === "Escape") target.blur();
    return;
  }
  const oneSecond = (sign) => nearestFrame(state.data.t_ns[state.frame] + sign * 1e9);
  const cursorT = () => state.data.t_ns[state.frame];
  let action;
  if (event.ctrlKey || event.metaKey) {
    action = {
      z: () => (event.shiftKey ? redo() : undo()),
      Z: () => redo(),
      y: () => redo(),
      s: () => saveReview(),
    }[event.key];
  } else {
    action = {
      " ": () => togglePlay(),
      ArrowRight: () => showFrame(event.shiftKey ? oneSecond(1) : state.frame + 1),
      ArrowLeft: () => showFrame(event.shiftKey ? oneSecond(-1) : state.frame - 1),
      Home: () => showFrame(0),
      End: () => showFrame(state.data.t_ns.length - 1),
      "[": () => selectTransition(-1),
      "]": () => selectTransition(1),
      m: () => moveTransition(state.selected, state.frame),
      M: () => moveTransition(state.selected, state.frame),
      o: () => restoreAutomatic(),
      O: () => restoreAutomatic(),
      a: () => setStatus("accepted"),
      A: () => setStatus("accepted"),
      r: () => setStatus("rejected"),
      R: () => setStatus("rejected"),
      g: () => document.getElementById("goto-frame").focus(),
      G: () => document.getElementById("goto-frame").focus(),
      "+": () => zoomAround(0.5, cursorT()),
      "=": () => zoomAround(0.5, cursorT()),
      "-": () => zoomAround(2, cursorT()),
      _: () => zoomAround(2, cursorT()),
      0: () => setView(fullView().t0, Infinity),
      f: () => zoomToFrames(),
      F: () => zoomToFrames(),
      1: () => setSpeed(1),
      2: () => setSpeed(0.5),
      4: () => setSpeed(0.25),
      n: () => state.queue.next && navigateTo(`/review/${state.queue.next}`),
      N: () => state.queue.previous && navigateTo(`/review/${state.queue.previous}`),
      Escape: () => cancelPointer(),
    }[event.key];
  }
  if (!action) return;
  event.preventDefault();
  state.keyAt = performance.now();
  action();
  state.keyAt = null;
}

function boundaryAt(geo, x) {
  let best = -1;
  state.final.forEach((item, k) => {
    const distance = Math.abs(geo.x(item.t) - x);
    if (distance <= HIT_PX && (best < 0 || distance < Math.abs(geo.x(state.final[best].t) - x))) best = k;
  });
  return best;
}

function dragTarget(k, t) {
  // A dragged boundary lands on a camera frame strictly between its neighbours.
  const times = state.data.t_ns;
  let frame = nearestFrame(t);
  const before = state.final[k - 1];
  const after = state.final[k + 1];
  while (before && frame < times.length - 1 && times[frame] <= before.t) frame++;
  while (after && frame > 0 && times[frame] >= after.t) frame--;
  return times[frame];
}

function cancelPointer() {
  if (!state.pointer) return;
  const wasDrag = state.pointer.mode === "boundary" && state.pointer.moved;
  state.pointer = null;
  if (wasDrag) showMessage("drag cancelled: nothing moved");
  draw();
}

function onMouse(canvas) {
  const pointer = (event) => {
    const box = canvas.getBoundingClientRect();
    return { x: event.clientX - box.left, y: event.clientY - box.top };
  };
  canvas.addEventListener("mousedown", (event) => {
    if (event.button !== 0) return;
    const geo = layout(canvas);
    const { x, y } = pointer(event);
    if (x < geo.left - 2) return;
    event.preventDefault();
    if (y < geo.overview.y + geo.overview.h + 2) {
      state.pointer = { mode: "overview", x0: x, moved: false };
      const span = state.view.t1 - state.view.t0;
      setView(geo.fullT(x) - span / 2, span);
      return;
    }
    const k = boundaryAt(geo, x);
    state.pointer = k >= 0
      ? { mode: "boundary", k, x0: x, moved: false, t: state.final[k].t }
      : { mode: "seek", x0: x, moved: false };
  });
  window.addEventListener("mousemove", (event) => {
    const press = state.pointer;
    const geo = layout(canvas);
    const { x } = pointer(event);
    if (!press) {
      canvas.style.cursor = boundaryAt(geo, x) >= 0 ? "ew-resize" : "crosshair";
      return;
    }
    if (!press.moved && Math.abs(x - press.x0) < DRAG_THRESHOLD_PX) return;
    press.moved = true;
    if (press.mode === "overview") {
      const span = state.view.t1 - state.view.t0;
      setView(geo.fullT(x) - span / 2, span);
    } else if (press.mode === "boundary") {
      press.t = dragTarget(press.k, geo.t(x));
      showFrame(nearestFrame(press.t)); // the camera at the new boundary while dragging
    } else {
      showFrame(nearestFrame(geo.t(x)));
    }
  });
  window.addEventListener("mouseup", (event) => {
    const press = state.pointer;
    if (!press) return;
    state.pointer = null;
    if (press.mode === "boundary") {
      state.selected = press.k;
      if (press.moved) {
        const frame = nearestFrame(press.t);
        const item = state.final[press.k];
        if (press.t !== item.t) setTransitionTime(press.k, press.t, `moved to frame ${state.data.frame_index[frame]}`);
      }
      updateReadout();
      draw();
    } else if (press.mode === "seek" && !press.moved) {
      const geo = layout(canvas);
      showFrame(nearestFrame(geo.t(pointer(event).x)));
    }
  });
  canvas.addEventListener("wheel", (event) => {
    event.preventDefault();
    const geo = layout(canvas);
    const horizontal = event.shiftKey || Math.abs(event.deltaX) > Math.abs(event.deltaY);
    if (horizontal) return pan(event.shiftKey ? event.deltaY : event.deltaX);
    const anchor = geo.t(Math.max(geo.left, Math.min(geo.right, pointer(event).x)));
    zoomAround(Math.exp(event.deltaY * 0.002), anchor);
  }, { passive: false });
}

// ---- review page: loading ----------------------------------------------------------------

function automaticTime(item, t0) {
  // The labelling rules' time: the server's automatic_t_ns; without it (an older server),
  // transitions.parquet's time unless label-qc applied a correction (origin "manual"), then the
  // time the first saved correction started from.
  if (typeof item.automatic_t_ns === "number") return item.automatic_t_ns;
  if (item.origin !== "manual") return item.t_ns;
  const first = state.saved.find((c) => c.index === item.index);
  return first ? Number(first.previous_t_ns - t0) : item.t_ns;
}

function applyTrial(body) {
  // The state of a freshly loaded review (the first load and "reload, keep my edits").
  state.data = body;
  state.palette = body.palette || FALLBACK_PALETTE;
  document.getElementById("trial-note").value = body.review.note;
  state.status = body.review.status;
  state.version = body.review.version;
  state.saved = parseCorrections(body.review.corrections);
  state.corrections = new Map();
  const latest = new Map(state.saved.map((c) => [c.index, c])); // the last one of each
  const t0 = BigInt(body.t0_ns);
  // t: the time on the page; applied: the time labels.parquet has (label-qc's, corrections
  // included once it ran); original: the automatic time, before any person moved it.
  state.final = (body.transitions.final || []).map((item) => {
    const correction = latest.get(item.index);
    const t = correction ? Number(correction.t_ns - t0) : item.t_ns;
    const band = "t_lo_ns" in item && "t_hi_ns" in item ? [item.t_lo_ns, item.t_hi_ns] : null;
    return { ...item, t, applied: item.t_ns, original: automaticTime(item, t0), band };
  });
  state.selected = Math.min(state.selected, Math.max(0, state.final.length - 1));
  state.labelsCache = null;
  state.revision++;
  state.scales = {};
  markSaved();
}

function buildLegend() {
  const legend = document.getElementById("legend");
  legend.replaceChildren();
  const item = (swatch, text) => {
    const span = document.createElement("span");
    span.className = "legend-item";
    span.append(swatch, text);
    legend.append(span);
  };
  const box = (colour, extra) => {
    const swatch = document.createElement("span");
    swatch.className = `chip ${extra || ""}`;
    swatch.style.background = colour;
    return swatch;
  };
  const line = (colour, style) => {
    const swatch = document.createElement("span");
    swatch.className = "line";
    swatch.style.borderLeft = `${style === "bold" ? 3 : 1.5}px ${style === "dashed" ? "dashed" : "solid"} ${colour}`;
    return swatch;
  };
  state.data.classes.forEach((name, label) => item(box(classColour(label)), name));
  item(box(classColour(-1)), "no label");
  item(box(`${state.palette.band}b0`, "band"), "95 % band");
  item(box(state.palette.contact), "foot contact");
  item(line(BOUNDARY_COLOUR, "solid"), "boundary");
  item(line(BOUNDARY_COLOUR, "dashed"), "automatic time (moved)");
  item(line(SELECTED_COLOUR, "bold"), "selected");
  item(line(CURSOR_COLOUR, "solid"), "current frame");
}

async function loadQueueNeighbours() {
  let body;
  try {
    body = await getJson("/api/queue");
  } catch (error) {
    return; // the buttons stay disabled
  }
  const names = body.trials.map((row) => row.trial);
  const here = names.indexOf(state.data.trial);
  state.queue.previous = here > 0 ? names[here - 1] : null;
  state.queue.next = here >= 0 ? names[here + 1] || null : names[0] || null;
  for (const [id, name] of [["prev-trial", state.queue.previous], ["next-trial", state.queue.next]]) {
    const button = document.getElementById(id);
    button.disabled = !name;
    if (name) button.querySelector("span").textContent = name;
  }
}

function medianPeriod(times) {
  const steps = [];
  for (let i = 1; i < times.length; i++) steps.push(times[i] - times[i - 1]);
  steps.sort((a, b) => a - b);
  return steps.length ? steps[steps.length >> 1] : 1e9 / 30;
}

function wirePage() {
  document.addEventListener("keydown", onKey);
  document.getElementById("save").addEventListener("click", saveReview);
  document.getElementById("reload-keep").addEventListener("click", reloadKeepingEdits);
  document.getElementById("undo").addEventListener("click", undo);
  document.getElementById("redo").addEventListener("click", redo);
  document.getElementById("restore").addEventListener("click", restoreAutomatic);
  document.getElementById("play").addEventListener("click", togglePlay);
  document.getElementById("speed").addEventListener("change", (event) => setSpeed(parseFloat(event.target.value)));
  document.getElementById("zoom-in").addEventListener("click", () => zoomAround(0.5, state.data.t_ns[state.frame]));
  document.getElementById("zoom-out").addEventListener("click", () => zoomAround(2, state.data.t_ns[state.frame]));
  document.getElementById("zoom-fit").addEventListener("click", () => setView(fullView().t0, Infinity));
  document.getElementById("zoom-frames").addEventListener("click", zoomToFrames);
  document.getElementById("trial-note").addEventListener("input", updateDirty);
  document.getElementById("goto").addEventListener("submit", (event) => {
    event.preventDefault();
    const field = document.getElementById("goto-frame");
    goToFrame(field.value);
    field.blur();
  });
  document.getElementById("to-queue").addEventListener("click", (event) => {
    event.preventDefault();
    navigateTo("/queue");
  });
  document.getElementById("prev-trial").addEventListener("click", () => navigateTo(`/review/${state.queue.previous}`));
  document.getElementById("next-trial").addEventListener("click", () => navigateTo(`/review/${state.queue.next}`));
  window.addEventListener("beforeunload", (event) => {
    if (state.leaving || !isDirty()) return;
    event.preventDefault();
    event.returnValue = ""; // the browser asks whether to leave with unsaved changes
  });
  onMouse(document.getElementById("timeline"));
  window.addEventListener("resize", draw);
}

async function showReview() {
  const trial = location.pathname.split("/").slice(2, 4).join("/");
  let body;
  try {
    body = await getJson(`/api/trial/${trial}`);
  } catch (error) {
    return showMessage(error.message, true);
  }
  applyTrial(body);
  state.period = medianPeriod(body.t_ns);
  state.view = fullView();
  document.getElementById("trial").textContent = body.trial;
  const verdict = document.getElementById("verdict");
  verdict.textContent = body.verdict;
  verdict.classList.add(body.verdict);
  buildLegend();
  wirePage();
  showReviewState();
  updateHistoryButtons();
  updateDirty();
  showFrame(0);
  await frameEntry(0, "rgb").promise.catch(() => {});
  // From navigation start (performance's time origin): data loaded, timeline drawn, frame shown.
  metrics.openMs = performance.now();
  loadQueueNeighbours();
}

if (document.body.dataset.page === "queue") showQueue();
else showReview();
