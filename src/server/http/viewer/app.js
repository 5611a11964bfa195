// graspd viewer: calls the public API only. No framework, no build step.
"use strict";

const $ = (id) => document.getElementById(id);
const state = { frame: null, answer: null, mapImages: {}, rgbBitmap: null, cameras: [], history: [] };

// Colours of src/render (the server's Accept: image/png drawing), so both agree.
const OPENING = "rgb(0,128,255)";
const FILTERED = "rgb(128,128,128)";
function qualityColour(q) {
  q = Number.isFinite(q) ? Math.min(1, Math.max(0, q)) : 0;
  const r = Math.round(Math.min(1, 2 * (1 - q)) * 255);
  const g = Math.round(Math.min(1, 2 * q) * 255);
  return `rgb(${r},${g},0)`;
}

// ---- API -------------------------------------------------------------------
function authHeaders() {
  const t = $("token").value.trim();
  return t ? { Authorization: `Bearer ${t}` } : {};
}
async function api(path, opts = {}) {
  const headers = Object.assign({}, opts.headers || {}, authHeaders());
  return fetch(path, Object.assign({}, opts, { headers }));
}
async function errorText(r) {
  try {
    const j = await r.json();
    return `${r.status}: ${j.error || JSON.stringify(j)}`;
  } catch (_) {
    return `${r.status} ${r.statusText}`;
  }
}
function setStatus(el, text, isError) {
  el.textContent = text;
  el.classList.toggle("error", !!isError);
}

// ---- pages -----------------------------------------------------------------
function route() {
  const page = location.hash === "#cameras" ? "cameras" : "detect";
  $("page-detect").hidden = page !== "detect";
  $("page-cameras").hidden = page !== "cameras";
  for (const p of ["detect", "cameras"]) {
    const a = $(`nav-${p}`);
    if (p === page) a.setAttribute("aria-current", "page");
    else a.removeAttribute("aria-current");
  }
  if (page === "cameras") loadCameras();
}

async function loadModel() {
  const sel = $("model");
  const r = await api("/v1/model");
  sel.textContent = "";
  if (!r.ok) {
    sel.append(new Option(`unavailable (${r.status})`, ""));
    return;
  }
  const m = await r.json();
  // One network per server: the list names it; another model is another replica.
  const label = m.arch ? `${m.id} (${m.arch}, ${m.modality}, ${m.input_size}px)` : m.id;
  sel.append(new Option(label, m.id));
}

async function loadCameras() {
  const r = await api("/v1/cameras");
  if (!r.ok) {
    setStatus($("import-status"), `listing cameras: ${await errorText(r)}`, true);
    return;
  }
  state.cameras = (await r.json()).cameras || [];
  const sel = $("camera");
  const keep = sel.value;
  sel.textContent = "";
  sel.append(new Option("none: pixel grasps only", ""));
  for (const c of state.cameras) sel.append(new Option(c.id, c.id));
  if (state.cameras.some((c) => c.id === keep)) sel.value = keep;
  const body = $("cameras").querySelector("tbody");
  body.textContent = "";
  for (const c of state.cameras) {
    const k = c.intrinsics || {};
    const view = c.roi === undefined || c.roi === null ? "centre crop" : JSON.stringify(c.roi);
    addRow(body, [c.id, `${c.width}×${c.height}`, `${k.fx}, ${k.fy}`, `${k.cx}, ${k.cy}`,
      String(c.depth_scale), c.robot_frame_id || "", view, c.description || ""]);
  }
}

async function loadExamples() {
  const r = await fetch("/ui/examples");
  if (!r.ok) return;
  const sel = $("example");
  for (const [i, e] of (await r.json()).examples.entries()) {
    const o = new Option(e.name, String(i));
    o.dataset.rgb = e.rgb;
    o.dataset.depth = e.depth;
    o.dataset.camera = e.camera_id;
    sel.append(o);
  }
}

// ---- frame choice ----------------------------------------------------------
async function chooseExample() {
  const o = $("example").selectedOptions[0];
  if (!o || !o.value) {
    state.frame = null;
    return;
  }
  $("rgb").value = "";
  $("depth").value = "";
  const [rgb, depth] = await Promise.all([o.dataset.rgb, o.dataset.depth].map((u) => fetch(u).then((r) => r.blob())));
  state.frame = { rgb, depth, name: o.textContent };
  if (state.cameras.some((c) => c.id === o.dataset.camera)) $("camera").value = o.dataset.camera;
  setStatus($("status"), `Example chosen: ${o.textContent}. Press Detect.`);
}

function chooseFiles() {
  $("example").value = "";
  const rgb = $("rgb").files[0] || null;
  const depth = $("depth").files[0] || null;
  state.frame = rgb || depth ? { rgb, depth, name: (rgb || depth).name } : null;
}

// ---- detect ----------------------------------------------------------------
async function detect(ev) {
  ev.preventDefault();
  const status = $("status");
  if (!state.frame) {
    setStatus(status, "Choose an example frame or upload an RGB and/or depth image first.", true);
    return;
  }
  const topK = parseInt($("top-k").value, 10);
  const minQ = parseFloat($("min-quality").value);
  if (!(topK >= 1) || !(minQ >= 0 && minQ <= 1)) {
    setStatus(status, "Top-k must be 1 or more and the minimum quality between 0 and 1.", true);
    return;
  }
  const form = new FormData();
  if (state.frame.rgb) form.append("rgb", state.frame.rgb, "rgb");
  if (state.frame.depth) form.append("depth", state.frame.depth, "depth");
  if ($("camera").value) form.append("camera_id", $("camera").value);
  if ($("geometry").value) form.append("geometry", $("geometry").value);
  form.append("top_k", String(topK));
  form.append("min_quality", String(minQ));
  form.append("maps", "png");
  $("run").disabled = true;
  setStatus(status, "Detecting…");
  const t0 = performance.now();
  try {
    const r = await api("/v1/detect", { method: "POST", body: form });
    const roundTrip = performance.now() - t0;
    if (!r.ok) {
      setStatus(status, `Refused: ${await errorText(r)}`, true);
      return;
    }
    const answer = await r.json();
    answer.round_trip_ms = roundTrip;
    await show(answer);
    const n = answer.grasps.length;
    setStatus(status, `${n} grasp${n === 1 ? "" : "s"} found in ${roundTrip.toFixed(0)} ms.`);
  } catch (e) {
    setStatus(status, `Request failed: ${e}`, true);
  } finally {
    $("run").disabled = false;
  }
}

function loadImage(src) {
  return new Promise((ok, fail) => {
    const img = new Image();
    img.onload = () => ok(img);
    img.onerror = () => fail(new Error("image did not decode"));
    img.src = src;
  });
}

async function show(answer) {
  state.answer = answer;
  state.rgbBitmap = null;
  if (state.frame.rgb) {
    try {
      state.rgbBitmap = await createImageBitmap(state.frame.rgb);
    } catch (_) {
      state.rgbBitmap = null; // drawn on a blank frame below
    }
  }
  state.mapImages = {};
  if (answer.maps) {
    for (const k of ["quality", "angle", "opening"]) {
      state.mapImages[k] = await loadImage(`data:image/png;base64,${answer.maps[k].data}`);
    }
  }
  draw();
  fillGrasps(answer);
  fillTimings(answer);
  const shown = JSON.parse(JSON.stringify(answer));
  if (shown.maps) {
    for (const k of ["quality", "angle", "opening"]) shown.maps[k].data = `(${answer.maps[k].data.length} base64 characters)`;
  }
  $("raw").textContent = JSON.stringify(shown, null, 2);
}

function overlayChoice() {
  return document.querySelector('input[name="overlay"]:checked').value;
}

function draw() {
  const a = state.answer;
  if (!a) return;
  const cv = $("view");
  const { width, height } = a.image;
  cv.width = width;
  cv.height = height;
  const g = cv.getContext("2d");
  g.fillStyle = "#444";
  g.fillRect(0, 0, width, height);
  if (state.rgbBitmap) g.drawImage(state.rgbBitmap, 0, 0, width, height);
  const which = overlayChoice();
  const img = state.mapImages[which];
  const c = a.image.crop;
  if (img) {
    g.save();
    g.globalAlpha = parseFloat($("opacity").value);
    g.imageSmoothingEnabled = false;
    g.drawImage(img, c.x, c.y, c.width, c.height);
    g.restore();
  }
  // The crop the network saw, dotted, so a centre crop is visible as such.
  g.save();
  g.setLineDash([4, 4]);
  g.strokeStyle = "rgba(255,255,255,0.7)";
  g.lineWidth = 1;
  g.strokeRect(c.x + 0.5, c.y + 0.5, c.width - 1, c.height - 1);
  g.restore();
  drawGrasps(g, a.grasps, width);
  const best = a.grasps[0];
  cv.setAttribute("aria-label", best
    ? `Frame ${width}×${height} with ${a.grasps.length} grasps; the best, quality ${best.quality.toFixed(3)}, at pixel ${best.center_px.map((v) => v.toFixed(0)).join(", ")}`
    : `Frame ${width}×${height}: no grasps found`);
  legend(which, a.maps);
}

function drawGrasps(g, grasps, width) {
  const lw = Math.max(2, Math.round(width / 213));
  const order = grasps.map((gr, i) => [gr, i + 1]);
  // Filtered first, then worst to best: the best is drawn last, on top.
  order.sort((x, y) => (isFiltered(y[0]) - isFiltered(x[0])) || (y[1] - x[1]));
  for (const [gr, rank] of order) {
    const p = gr.corners_px;
    const edge = (i, j, colour, dashed) => {
      g.beginPath();
      g.setLineDash(dashed ? [4, 4] : []);
      g.strokeStyle = colour;
      g.lineWidth = lw;
      g.moveTo(p[i][0], p[i][1]);
      g.lineTo(p[j][0], p[j][1]);
      g.stroke();
    };
    if (isFiltered(gr)) {
      for (const [i, j] of [[0, 1], [1, 2], [2, 3], [3, 0]]) edge(i, j, FILTERED, true);
      continue;
    }
    edge(0, 1, OPENING);
    edge(2, 3, OPENING);
    edge(1, 2, qualityColour(gr.quality));
    edge(3, 0, qualityColour(gr.quality));
    g.setLineDash([]);
    g.font = `bold ${Math.max(12, lw * 5)}px system-ui, sans-serif`;
    g.textAlign = "center";
    g.textBaseline = "middle";
    g.lineWidth = 3;
    g.strokeStyle = "black";
    g.strokeText(String(rank), gr.center_px[0], gr.center_px[1]);
    g.fillStyle = "white";
    g.fillText(String(rank), gr.center_px[0], gr.center_px[1]);
  }
}

function isFiltered(gr) {
  return gr.filtered_reason ? 1 : 0;
}

function legend(which, maps) {
  const base = "Grasps: blue edges open, the jaw edges run red (quality 0) to green (1); the number is the rank.";
  const el = $("legend");
  if (which === "none" || !maps) {
    el.textContent = base;
    return;
  }
  const r = maps[which].range;
  const text = {
    quality: `quality ${r[0]} to ${r[1]}, dark purple to yellow`,
    angle: `grasp angle ${deg(r[0])}° to ${deg(r[1])}°, around the colour wheel (red at both ends)`,
    opening: `gripper opening 0 to ${r[1].toFixed(1)} network px, dark purple to yellow`,
  }[which];
  el.textContent = `Overlay: ${text}, over the ${maps.width}×${maps.height} network view. ${base}`;
}

const deg = (rad) => (rad * 180 / Math.PI).toFixed(1);
const fmt = (v, d) => (v === undefined || v === null ? "—" : Number(v).toFixed(d));

function addRow(body, cells) {
  const tr = document.createElement("tr");
  for (const c of cells) {
    const td = document.createElement("td");
    td.textContent = c;
    tr.append(td);
  }
  body.append(tr);
}

// The table's numbers are the API's JSON at fixed precision (tests compare them).
function fillGrasps(a) {
  const body = $("grasps").querySelector("tbody");
  body.textContent = "";
  a.grasps.forEach((gr, i) => {
    const p = gr.pose;
    addRow(body, [
      String(i + 1), fmt(gr.quality, 3), `${fmt(gr.center_px[0], 1)}, ${fmt(gr.center_px[1], 1)}`,
      deg(gr.angle_rad), fmt(gr.opening_px, 1),
      p ? p.position_m.map((v) => v.toFixed(4)).join(", ") : "—",
      p ? deg(p.yaw_rad) : "—", p ? fmt(p.opening_m, 4) : "—", p ? fmt(p.depth_m, 4) : "—",
      gr.filtered_reason || (p ? "" : "no camera profile: no pose"),
    ]);
  });
}

function fillTimings(a) {
  const body = $("timings").querySelector("tbody");
  body.textContent = "";
  const t = a.service_timings_us || {};
  for (const [name, key] of [["decode and preprocess", "decode_us"], ["wait for a batch", "queue_us"],
    ["inference", "inference_us"], ["post-process and poses", "postprocess_us"], ["total in the service", "total_us"]]) {
    addRow(body, [name, fmt((t[key] || 0) / 1000, 1)]);
  }
  addRow(body, ["round trip from this browser", fmt(a.round_trip_ms, 1)]);
  addRow(body, [`frames in its batch`, String(a.batch_size)]);
}

// ---- live service panel ----------------------------------------------------
function parseMetrics(text) {
  const out = [];
  for (const line of text.split("\n")) {
    if (!line || line[0] === "#") continue;
    const m = line.match(/^([A-Za-z_:][\w:]*)(?:\{(.*)\})?\s+(\S+)/);
    if (!m) continue;
    const labels = {};
    if (m[2]) for (const l of m[2].matchAll(/(\w+)="((?:[^"\\]|\\.)*)"/g)) labels[l[1]] = l[2];
    out.push({ name: m[1], labels, value: parseFloat(m[3]) });
  }
  return out;
}

const isDetect = (l) => /detect|infer/i.test(l.method || "");
const isSuccess = (l) => l.code === "200" || l.code === "Ok";

function snapshot(series) {
  const s = { t: performance.now(), buckets: {}, requests: 0, batchSum: 0, batchCount: 0, batchBuckets: {} };
  for (const x of series) {
    if (x.name === "graspd_queue_depth") s.queue = x.value;
    else if (x.name === "graspd_in_flight") s.inFlight = x.value;
    else if (x.name === "graspd_batch_size_sum") s.batchSum = x.value;
    else if (x.name === "graspd_batch_size_count") s.batchCount = x.value;
    else if (x.name === "graspd_batch_size_bucket") s.batchBuckets[x.labels.le] = x.value;
    else if (x.name === "graspd_requests_total" && isDetect(x.labels)) s.requests += x.value;
    else if (x.name === "graspd_request_duration_seconds_bucket" && isDetect(x.labels) && isSuccess(x.labels)) {
      s.buckets[x.labels.le] = (s.buckets[x.labels.le] || 0) + x.value;
    }
  }
  return s;
}

// Prometheus' histogram_quantile: linear inside the bucket the rank falls in.
function quantile(q, cumulative) {
  const les = Object.keys(cumulative).sort((a, b) => parseFloat(a) - parseFloat(b));
  const total = cumulative["+Inf"] || 0;
  if (!total) return null;
  const rank = q * total;
  let prevLe = 0;
  let prevCount = 0;
  for (const le of les) {
    const c = cumulative[le];
    if (c >= rank) {
      if (le === "+Inf") return { seconds: prevLe, above: true };
      const upper = parseFloat(le);
      const f = c === prevCount ? 0 : (rank - prevCount) / (c - prevCount);
      return { seconds: prevLe + (upper - prevLe) * f, above: false };
    }
    prevLe = le === "+Inf" ? prevLe : parseFloat(le);
    prevCount = c;
  }
  return null;
}

const WINDOW_MS = 30000;

async function poll() {
  try {
    const ready = await fetch("/readyz");
    const text = (await ready.text()).trim();
    const el = $("svc-ready");
    el.textContent = ready.ok ? "ready" : (text.includes("draining") ? "draining" : "warming up");
    el.className = ready.ok ? "ok" : "bad";
  } catch (_) {
    $("svc-ready").textContent = "unreachable";
    $("svc-ready").className = "bad";
    return;
  }
  const r = await api("/metrics").catch(() => null);
  if (!r || !r.ok) {
    $("svc-window").textContent = r && (r.status === 401 || r.status === 403)
      ? "The server's /metrics needs a token: enter it above." : "/metrics did not answer.";
    return;
  }
  const now = snapshot(parseMetrics(await r.text()));
  state.history.push(now);
  while (state.history.length > 2 && now.t - state.history[1].t >= WINDOW_MS) state.history.shift();
  const old = state.history[0];
  const span = (now.t - old.t) / 1000;
  $("svc-queue").textContent = String(now.queue ?? "—");
  $("svc-inflight").textContent = String(now.inFlight ?? "—");
  const windowed = state.history.length > 1 && now.requests > old.requests;
  const base = windowed ? old : { buckets: {}, requests: 0, batchSum: 0, batchCount: 0, batchBuckets: {} };
  const dCount = now.batchCount - base.batchCount;
  $("svc-batch").textContent = dCount > 0 ? ((now.batchSum - base.batchSum) / dCount).toFixed(2) : "—";
  const sizes = [];
  let below = 0;
  for (const le of Object.keys(now.batchBuckets).sort((a, b) => parseFloat(a) - parseFloat(b))) {
    const n = now.batchBuckets[le] - (base.batchBuckets[le] || 0);
    if (n - below > 0) sizes.push(`≤${le}: ${n - below}`);
    below = n;
  }
  $("svc-batches").textContent = sizes.length ? sizes.join(", ") : "—";
  const delta = {};
  for (const le of Object.keys(now.buckets)) delta[le] = now.buckets[le] - (base.buckets[le] || 0);
  const n = now.requests - base.requests;
  $("svc-rate").textContent = windowed ? `${n} in ${span.toFixed(0)} s (${(n / span).toFixed(2)}/s)` : `${n} since start`;
  for (const [id, q] of [["svc-p50", 0.5], ["svc-p99", 0.99]]) {
    const v = quantile(q, delta);
    $(id).textContent = v ? `${v.above ? "> " : ""}${(v.seconds * 1000).toFixed(1)} ms` : "—";
  }
  $("svc-window").textContent = windowed
    ? `Successful detect requests over the last ${span.toFixed(0)} s, from the server's /metrics every 2 s.`
    : "Since the server started (no detect request in the last 30 s), from its /metrics every 2 s.";
}

// ---- camera import ---------------------------------------------------------
async function importCamera(ev) {
  ev.preventDefault();
  const status = $("import-status");
  const id = $("import-id").value.trim();
  if (!/^[A-Za-z0-9._-]+$/.test(id)) {
    setStatus(status, "The camera id is letters, digits, '.', '_' or '-'.", true);
    $("import-id").focus();
    return;
  }
  const intr = $("intrinsics").files[0];
  const extr = $("extrinsics").files[0];
  if (!intr && !extr) {
    setStatus(status, "Choose an intrinsics and/or an extrinsics file.", true);
    return;
  }
  const files = {};
  if (intr) {
    files.intrinsics = await intr.text();
    if ($("intrinsics-format").value) files.intrinsics_format = $("intrinsics-format").value;
  }
  if (extr) {
    files.extrinsics = await extr.text();
    if ($("extrinsics-format").value) files.extrinsics_format = $("extrinsics-format").value;
  }
  const body = { import: files };
  const scale = parseFloat($("import-depth-scale").value);
  if (Number.isFinite(scale)) body.depth_scale = scale;
  const opening = parseFloat($("import-max-opening").value);
  const jaw = parseFloat($("import-jaw-length").value);
  if (Number.isFinite(opening) || Number.isFinite(jaw)) {
    body.gripper = { max_opening_m: opening, jaw_length_m: jaw };
  }
  const robotFrame = $("import-robot-frame").value.trim();
  if (robotFrame) body.robot_frame_id = robotFrame;
  $("import").disabled = true;
  try {
    const r = await api(`/v1/cameras/${encodeURIComponent(id)}`, {
      method: "PUT", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body),
    });
    if (!r.ok) {
      setStatus(status, `Refused: ${await errorText(r)}`, true);
      return;
    }
    const out = await r.json();
    const notes = (out.notes || []).join(" ");
    setStatus(status, `Camera ${out.camera.id} ${out.created ? "created" : "updated"}. ${notes}`.trim());
    await loadCameras();
  } finally {
    $("import").disabled = false;
  }
}

// ---- start -----------------------------------------------------------------
function start() {
  $("token").value = sessionStorage.getItem("graspd-token") || "";
  $("token").addEventListener("change", () => {
    sessionStorage.setItem("graspd-token", $("token").value.trim());
    loadModel();
    loadCameras();
  });
  window.addEventListener("hashchange", route);
  $("detect-form").addEventListener("submit", detect);
  $("import-form").addEventListener("submit", importCamera);
  $("example").addEventListener("change", chooseExample);
  $("rgb").addEventListener("change", chooseFiles);
  $("depth").addEventListener("change", chooseFiles);
  for (const r of document.querySelectorAll('input[name="overlay"]')) r.addEventListener("change", draw);
  $("opacity").addEventListener("input", draw);
  route();
  loadModel();
  loadCameras();
  loadExamples();
  poll();
  setInterval(poll, 2000);
}

start();
