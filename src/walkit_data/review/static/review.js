// The review page and the queue page of `walkit-data review` (no network beyond this server).
// Times from /api/trial are nanoseconds relative to t0_ns (a string: int64 does not fit a
// JavaScript number); absolute times for review.json are rebuilt with BigInt.
"use strict";

const CLASS_COLOURS = ["#9e9e9e", "#4caf50", "#2196f3", "#ff9800"]; // STOP WALK TR TL
const NO_LABEL = "#ffffff";
const PREFETCH_FRAMES = 8;

// Measurements read by the browser test: key press to image decoded, page open.
const metrics = { steps: [], depthSteps: [], openMs: null };
window.walkitReview = { metrics };

function token() {
  // This run's token: the server writes it into its own pages (no other site can read them).
  const config = document.getElementById("walkit-config");
  return config ? JSON.parse(config.textContent).token : "";
}

function showMessage(text, isError) {
  const box = document.getElementById("message");
  box.textContent = text;
  box.className = isError ? "error" : "";
}

// ---- queue page --------------------------------------------------------------------------

async function showQueue() {
  const response = await fetch("/api/queue");
  const body = await response.json();
  if (!response.ok) return showMessage(body.error, true);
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

// ---- review page -------------------------------------------------------------------------

const state = {
  data: null,
  frame: 0,
  playing: null,
  selected: 0,
  final: [], // final transitions as shown: {index, from_label, to_label, t, original, band}
  // review.json's corrections: `saved` is the history as loaded or last saved, every one in
  // order and never changed here; `corrections` holds the unsaved one per transition (index ->
  // correction), appended to the history on save. t_ns/previous_t_ns are BigInt.
  saved: [],
  corrections: new Map(),
  status: "pending",
  version: 0,
  drag: null,
  keyAt: null,
};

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

function showFrame(index) {
  const count = state.data.t_ns.length;
  state.frame = Math.max(0, Math.min(count - 1, index));
  const pressed = state.keyAt;
  state.keyAt = null;
  for (const [id, kind, list] of [["rgb", "rgb", metrics.steps], ["depth", "depth", metrics.depthSteps]]) {
    const img = document.getElementById(id);
    img.src = frameUrl(state.frame, kind);
    img.decode().then(() => {
      if (pressed !== null) list.push(performance.now() - pressed);
    }, () => {}); // a newer frame replaced this one before it decoded
  }
  for (let ahead = 1; ahead <= PREFETCH_FRAMES && state.frame + ahead < count; ahead++) {
    new Image().src = frameUrl(state.frame + ahead, "rgb");
    new Image().src = frameUrl(state.frame + ahead, "depth");
  }
  const seconds = state.data.t_ns[state.frame] / 1e9;
  document.getElementById("position").textContent =
    `frame ${state.data.frame_index[state.frame]} · ${seconds.toFixed(3)} s`;
  draw();
}

function finalLabels() {
  // The final labels as the corrections make them: frames between a transition's old and new
  // time take the label on the other side of it.
  const labels = (state.data.labels.final || []).slice();
  const times = state.data.t_ns;
  for (const item of state.final) {
    if (item.t === item.original) continue;
    const label = item.t < item.original ? item.to_label : item.from_label;
    const lo = Math.min(item.t, item.original);
    const hi = Math.max(item.t, item.original);
    for (let i = 0; i < times.length; i++) if (times[i] >= lo && times[i] < hi) labels[i] = label;
  }
  return labels;
}

const TRACKS = ["JOY", "VEL", "Xsens", "final", "contacts", "v", "w"];

function layout(canvas) {
  const top = 16;
  const height = (canvas.height - top - 4) / TRACKS.length;
  const left = 60;
  const width = canvas.width - left - 8;
  const times = state.data.t_ns;
  const span = Math.max(1, times[times.length - 1] - times[0]);
  return {
    top, height, left, width,
    x: (t) => left + ((t - times[0]) / span) * width,
    t: (x) => times[0] + ((x - left) / width) * span,
  };
}

function drawLabels(ctx, geo, row, labels) {
  const times = state.data.t_ns;
  const y = geo.top + row * geo.height + 2;
  for (let i = 0; i < labels.length; i++) {
    const x0 = geo.x(times[i]);
    const x1 = i + 1 < times.length ? geo.x(times[i + 1]) : x0 + 1;
    ctx.fillStyle = labels[i] >= 0 ? CLASS_COLOURS[labels[i]] : NO_LABEL;
    ctx.fillRect(x0, y, Math.max(1, x1 - x0), geo.height - 4);
  }
}

function drawSignal(ctx, geo, row, series, colours) {
  const times = state.data.t_ns;
  const y0 = geo.top + row * geo.height + 2;
  const h = geo.height - 4;
  const values = series.flat().filter((v) => v !== null);
  const lo = Math.min(0, ...values);
  const hi = Math.max(1e-6, ...values);
  series.forEach((values, k) => {
    ctx.strokeStyle = colours[k];
    ctx.beginPath();
    values.forEach((v, i) => {
      if (v === null) return;
      const x = geo.x(times[i]);
      const y = y0 + h - ((v - lo) / (hi - lo)) * h;
      if (i === 0) ctx.moveTo(x, y);
      else ctx.lineTo(x, y);
    });
    ctx.stroke();
  });
}

function draw() {
  const canvas = document.getElementById("timeline");
  if (canvas.width !== canvas.clientWidth) canvas.width = canvas.clientWidth;
  const ctx = canvas.getContext("2d");
  const geo = layout(canvas);
  const data = state.data;
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  ctx.font = "11px sans-serif";
  TRACKS.forEach((name, row) => {
    ctx.fillStyle = "#333";
    ctx.fillText(name, 4, geo.top + row * geo.height + geo.height / 2 + 4);
  });
  drawLabels(ctx, geo, 0, data.labels.joy || []);
  drawLabels(ctx, geo, 1, data.labels.vel || []);
  drawLabels(ctx, geo, 2, data.labels.xsens || []);
  drawLabels(ctx, geo, 3, finalLabels());
  const contacts = ["lh", "lt", "rh", "rt"].filter((c) => data.contacts[c]);
  contacts.forEach((c, k) => {
    const y = geo.top + 4 * geo.height + 2 + (k * (geo.height - 4)) / contacts.length;
    const h = (geo.height - 4) / contacts.length - 1;
    ctx.fillStyle = k < 2 ? "#7b1fa2" : "#00838f";
    data.contacts[c].forEach((on, i) => {
      if (on === 1) ctx.fillRect(geo.x(data.t_ns[i]), y, 1.5, h);
    });
  });
  drawSignal(ctx, geo, 5, [data.signals.v_ref || [], data.signals.v_odom || []], ["#999", "#000"]);
  drawSignal(ctx, geo, 6, [data.signals.w_ref || [], data.signals.w_odom || []], ["#999", "#000"]);
  // Final transitions: uncertainty band (where the labels carry one), boundary, selection.
  state.final.forEach((item, k) => {
    if (item.band) {
      ctx.fillStyle = "rgba(255, 0, 0, 0.15)";
      const x0 = geo.x(item.band[0]);
      ctx.fillRect(x0, geo.top, Math.max(2, geo.x(item.band[1]) - x0), TRACKS.length * geo.height);
    }
    const x = geo.x(item.t);
    ctx.strokeStyle = k === state.selected ? "#d00" : "#444";
    ctx.lineWidth = k === state.selected ? 2 : 1;
    ctx.beginPath();
    ctx.moveTo(x, geo.top);
    ctx.lineTo(x, geo.top + TRACKS.length * geo.height);
    ctx.stroke();
    if (item.t !== item.original) {
      ctx.setLineDash([3, 3]);
      ctx.strokeStyle = "#888";
      ctx.beginPath();
      ctx.moveTo(geo.x(item.original), geo.top + 3 * geo.height);
      ctx.lineTo(geo.x(item.original), geo.top + 4 * geo.height);
      ctx.stroke();
      ctx.setLineDash([]);
    }
  });
  ctx.lineWidth = 1;
  const cursor = geo.x(data.t_ns[state.frame]);
  ctx.strokeStyle = "#000";
  ctx.beginPath();
  ctx.moveTo(cursor, 0);
  ctx.lineTo(cursor, canvas.height);
  ctx.stroke();
}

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
    note.addEventListener("input", () => { correction.note = note.value; });
    entry.append(note);
    list.append(entry);
  }
}

function data() {
  return state.data;
}

function moveTransition(k, frame) {
  const item = state.final[k];
  if (!item) return;
  const t = state.data.t_ns[frame];
  const before = state.final[k - 1];
  const after = state.final[k + 1];
  if ((before && t <= before.t) || (after && t >= after.t)) {
    return showMessage(`transition ${item.index} must stay between its neighbours`, true);
  }
  const t0 = BigInt(state.data.t0_ns);
  const existing = state.corrections.get(item.index);
  const noteField = document.getElementById("change-note");
  // The time before this correction: where the last save left the transition.
  const previous = existing ? existing.previous_t_ns : t0 + BigInt(item.t);
  item.t = t;
  state.corrections.set(item.index, {
    index: item.index,
    from_label: item.from_label,
    to_label: item.to_label,
    t_ns: t0 + BigInt(t),
    previous_t_ns: previous,
    author: state.data.author,
    at: new Date().toISOString(),
    note: noteField.value || (existing ? existing.note : ""),
  });
  noteField.value = "";
  showMessage(`transition ${item.index} moved to frame ${state.data.frame_index[frame]} (not saved)`);
  showReviewState();
  draw();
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
  const response = await fetch(`/review/${state.data.trial}`, {
    method: "POST", headers, body: reviewJson(),
  });
  const body = await response.json();
  if (!response.ok) return showMessage(`not saved: ${body.error}`, true);
  state.version = body.version;
  state.saved = parseCorrections(body.corrections);
  state.corrections.clear();
  showMessage(`saved review.json (version ${body.version})`);
  showReviewState();
}

function togglePlay() {
  if (state.playing !== null) {
    clearInterval(state.playing);
    state.playing = null;
    return;
  }
  state.playing = setInterval(() => {
    if (state.frame + 1 >= state.data.t_ns.length) return togglePlay();
    showFrame(state.frame + 1);
  }, 1000 / 30);
}

function selectTransition(step) {
  if (!state.final.length) return;
  const t = state.data.t_ns[state.frame];
  let k;
  if (step > 0) {
    k = state.final.findIndex((item) => item.t > t);
    if (k < 0) k = state.final.length - 1;
  } else {
    k = state.final.length - 1;
    while (k > 0 && state.final[k].t >= t) k--;
  }
  state.selected = k;
  showFrame(nearestFrame(state.final[k].t));
}

function onKey(event) {
  if (event.target instanceof HTMLInputElement) return;
  const oneSecond = (sign) => nearestFrame(state.data.t_ns[state.frame] + sign * 1e9);
  const actions = {
    " ": () => togglePlay(),
    ArrowRight: () => showFrame(event.shiftKey ? oneSecond(1) : state.frame + 1),
    ArrowLeft: () => showFrame(event.shiftKey ? oneSecond(-1) : state.frame - 1),
    "[": () => selectTransition(-1),
    "]": () => selectTransition(1),
    m: () => moveTransition(state.selected, state.frame),
    a: () => { state.status = "accepted"; showReviewState(); },
    r: () => { state.status = "rejected"; showReviewState(); },
  };
  const action = actions[event.key];
  if (!action) return;
  event.preventDefault();
  state.keyAt = performance.now();
  action();
  state.keyAt = null;
}

function onMouse(canvas) {
  const pointer = (event) => event.clientX - canvas.getBoundingClientRect().left;
  canvas.addEventListener("mousedown", (event) => {
    const geo = layout(canvas);
    const x = pointer(event);
    const k = state.final.findIndex((item) => Math.abs(geo.x(item.t) - x) <= 5);
    if (k >= 0) {
      state.selected = k;
      state.drag = k;
    } else {
      showFrame(nearestFrame(geo.t(x)));
    }
    draw();
  });
  canvas.addEventListener("mousemove", (event) => {
    if (state.drag === null) return;
    showFrame(nearestFrame(layout(canvas).t(pointer(event))));
  });
  window.addEventListener("mouseup", () => {
    if (state.drag === null) return;
    const k = state.drag;
    state.drag = null;
    moveTransition(k, state.frame);
  });
}

async function showReview() {
  const trial = location.pathname.split("/").slice(2, 4).join("/");
  const response = await fetch(`/api/trial/${trial}`);
  const body = await response.json();
  if (!response.ok) return showMessage(body.error, true);
  state.data = body;
  document.getElementById("trial").textContent = body.trial;
  const verdict = document.getElementById("verdict");
  verdict.textContent = body.verdict;
  verdict.classList.add(body.verdict);
  document.getElementById("token-field").hidden = !body.token_required;
  document.getElementById("trial-note").value = body.review.note;
  state.status = body.review.status;
  state.version = body.review.version;
  state.saved = parseCorrections(body.review.corrections);
  const latest = new Map(state.saved.map((c) => [c.index, c])); // the last one of each
  const t0 = BigInt(body.t0_ns);
  state.final = (body.transitions.final || []).map((item) => {
    const correction = latest.get(item.index);
    const t = correction ? Number(correction.t_ns - t0) : item.t_ns;
    const band = "t_lo_ns" in item && "t_hi_ns" in item ? [item.t_lo_ns, item.t_hi_ns] : null;
    return { ...item, t, original: item.t_ns, band };
  });
  document.addEventListener("keydown", onKey);
  document.getElementById("save").addEventListener("click", save);
  const canvas = document.getElementById("timeline");
  onMouse(canvas);
  window.addEventListener("resize", draw);
  showReviewState();
  showFrame(0);
  await document.getElementById("rgb").decode().catch(() => {});
  // From navigation start (performance's time origin): data loaded, timeline drawn, frame shown.
  metrics.openMs = performance.now();
}

if (document.body.dataset.page === "queue") showQueue();
else showReview();
