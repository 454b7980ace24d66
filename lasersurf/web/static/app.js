// lasersurf live: the pages (Rig, Adjust, Scan, Sessions) on one websocket and a few JSON routes.
"use strict";

const $ = (id) => document.getElementById(id);
const S = { client: null, control: false, snap: null, page: "rig", job: null, ws: null, frameUrl: null,
            frames: 0, viewer: null, lastJob: null };

// ---------------------------------------------------------------- messages

function toast(text, kind) {
  const t = $("toast");
  t.textContent = text; t.className = kind || ""; t.hidden = false;
  clearTimeout(toast.timer);
  toast.timer = setTimeout(() => { t.hidden = true; }, kind === "info" ? 3000 : 8000);
}

async function post(path, body) {
  const res = await fetch(path, {
    method: "POST", headers: { "Content-Type": "application/json", "X-Lasersurf-Client": S.client || "" },
    body: JSON.stringify(body || {}),
  });
  const data = await res.json().catch(() => ({ error: `${res.status} ${res.statusText}` }));
  if (!res.ok) { toast(data.error || `${res.status}`); throw new Error(data.error); }
  return data;
}

async function get(path) {
  const res = await fetch(path);
  const data = await res.json();
  if (!res.ok) { toast(data.error || `${res.status}`); throw new Error(data.error); }
  return data;
}

function connect() {
  const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`);
  ws.binaryType = "arraybuffer";
  S.ws = ws;
  ws.onopen = () => { $("conn").textContent = "connected"; $("conn").className = "badge on"; };
  ws.onclose = () => {
    $("conn").textContent = "disconnected"; $("conn").className = "badge off";
    S.control = false; showRole();
    setTimeout(connect, 2000);
  };
  ws.onmessage = (e) => { if (typeof e.data === "string") onText(JSON.parse(e.data)); else onBinary(e.data); };
}

function send(obj) { if (S.ws && S.ws.readyState === 1) S.ws.send(JSON.stringify(obj)); }

function onText(m) {
  switch (m.type) {
    case "hello":
      S.client = m.client; S.control = m.control; S.snap = m;
      showRole(); fillRig(m); fillAdjust(m.adjust); fillScanForm(m); showJob(m.job);
      send({ op: "page", page: S.page });
      break;
    case "state": S.snap.state = m.state; showState(m.state); $("take-control").hidden = S.control || m.controller; break;
    case "control": S.control = m.control; showRole(); if (m.message && !m.control) toast(m.message, "info"); break;
    case "adjust": fillAdjust(m.adjust); break;
    case "job": showJob(m.job); break;
    case "progress": if (!S.job || m.job === S.job.name) showProgress(m); break;
    case "error": toast(m.message); break;
  }
}

function onBinary(buf) {
  const view = new DataView(buf);
  const kind = view.getUint8(0), len = view.getUint32(1, true);
  const header = JSON.parse(new TextDecoder().decode(new Uint8Array(buf, 5, len)));
  const payload = buf.slice(5 + len);
  if (kind === 1) { showFrame(header, payload); return; }
  if (S.job && header.job !== S.job.name) return; // points of an earlier job, still on their way
  if (kind === 2) { addPoints(header.count, payload, header.laser); showProgress(header); }
  else if (kind === 3) { // the whole cloud so far (a page opened mid-scan)
    S.viewer.clear();
    const xyz = new Float32Array(payload, 0, header.count * 3);
    const rgb = new Uint8Array(payload, header.count * 12, header.count * 3);
    const lasers = new Uint8Array(header.count);
    let at = 0;
    header.counts.forEach((n, i) => { lasers.fill(header.lasers[i], at, at + n); at += n; });
    S.viewer.add(xyz, rgb, lasers);
    showProgress(header);
  }
}

function addPoints(n, payload, laser) {
  if (!n) return;
  S.viewer.add(new Float32Array(payload, 0, n * 3), new Uint8Array(payload, n * 12, n * 3), laser);
}

// ---------------------------------------------------------------- pages

function showPage(name) {
  if (!["rig", "adjust", "scan", "sessions"].includes(name)) name = "rig";
  S.page = name;
  document.querySelectorAll(".page").forEach((p) => p.classList.toggle("active", p.id === `page-${name}`));
  document.querySelectorAll("#tabs a").forEach((a) => a.classList.toggle("active", a.dataset.page === name));
  send({ op: "page", page: name });
  if (name === "sessions") loadSessions();
  if (name === "scan") S.viewer.dirty = true;
}

function showRole() {
  const r = $("role");
  r.textContent = S.control ? "controlling" : "watching";
  r.className = "badge " + (S.control ? "on" : "watch");
  $("take-control").hidden = S.control || (S.snap && S.snap.controller);
  document.querySelectorAll("main button, main input, main select").forEach((el) => {
    if (!("always" in el.dataset)) el.disabled = !S.control;  // watching pages see, they do not act
  });
  if (S.job !== null) showJob(S.job);
}

// ---------------------------------------------------------------- rig

function fillRig(m) {
  const r = m.rig;
  $("rig-kind").textContent = r.simulated ? "simulated rig" : "real rig";
  $("board-name").textContent = r.board;
  $("board-firmware").textContent = r.firmware || "-";
  $("camera-name").textContent = r.camera;
  $("camera-size").textContent = `${r.width} x ${r.height}`;
  $("calibrated").textContent = r.calibrated ? "rig model loaded" : "none (scans need --calibration)";
  $("device-row").hidden = r.simulated;
  const box = $("lasers");
  box.innerHTML = "";
  r.lasers.forEach((k) => {
    const l = document.createElement("label");
    l.innerHTML = `<input type="checkbox" data-laser="${k}"> laser ${k}`;
    box.appendChild(l);
  });
  box.querySelectorAll("input").forEach((el) => el.addEventListener("change", () =>
    post("/api/rig/laser", { index: Number(el.dataset.laser), on: el.checked }).catch(() => {})));
  const sel = $("adj-laser");
  sel.innerHTML = r.lasers.map((k) => `<option value="${k}">${k}</option>`).join("");
  showState(m.state);
  showRole();
}

function showState(s) {
  $("angle").textContent = s.angle_deg.toFixed(2);
  $("busy").textContent = s.busy || "no";
  $("motor").checked = s.motor;
  document.querySelectorAll("#lasers input").forEach((el) => { el.checked = s.lasers_on.includes(Number(el.dataset.laser)); });
  if (s.exposure_s && document.activeElement !== $("exposure")) $("exposure").value = +(s.exposure_s * 1000).toFixed(3);
  if (s.gain && document.activeElement !== $("gain")) $("gain").value = s.gain;
}

function rigEvents() {
  $("motor").addEventListener("change", () => post("/api/rig/motor", { on: $("motor").checked }).catch(() => {}));
  document.querySelectorAll("[data-turn]").forEach((b) => b.addEventListener("click", () =>
    post("/api/rig/turn", { degrees: Number(b.dataset.turn) }).catch(() => {})));
  $("turn-go").addEventListener("click", () => post("/api/rig/turn", { degrees: Number($("turn-by").value) }).catch(() => {}));
  $("sensor-read").addEventListener("click", async () => {
    const r = await post("/api/rig/sensor", { channel: 0 }); $("sensor-value").textContent = `${r.value} (0..1023)`;
  });
  $("all-off").addEventListener("click", () => post("/api/rig/safe", {}).catch(() => {}));
  $("camera-apply").addEventListener("click", () => post("/api/rig/camera", {
    exposure_s: $("exposure").value ? Number($("exposure").value) / 1000 : null,
    gain: $("gain").value ? Number($("gain").value) : null }).catch(() => {}));
  $("device-open").addEventListener("click", () => post("/api/rig/camera", { device: $("device").value }).catch(() => {}));
  $("picture").addEventListener("click", async () => {
    const res = await fetch("/api/rig/frame.jpg");
    if (!res.ok) { toast((await res.json()).error); return; }
    $("picture-img").src = URL.createObjectURL(await res.blob());
  });
}

// ---------------------------------------------------------------- adjust

function fillAdjust(a) {
  if (!a) return;
  S.adjust = a;
  const d = a.detection;
  const set = (id, v) => { if (document.activeElement !== $(id)) $(id).value = v; };
  set("adj-laser", a.laser);
  set("adj-background", a.background);
  set("adj-channel", d.channel); set("adj-method", d.method);
  set("adj-threshold", d.threshold); set("adj-threshold-n", d.threshold);
  $("adj-otsu").checked = d.otsu;
  set("adj-minw", d.min_width); set("adj-maxw", d.max_width);
  const roi = d.roi || ["", "", "", ""];
  ["roi-r0", "roi-r1", "roi-c0", "roi-c1"].forEach((id, i) => set(id, roi[i]));
  $("adj-mask").checked = a.mask_to_crop;
  set("crop-d", a.crop.diameter); set("crop-h", a.crop.height); set("crop-z", a.crop.z_min);
  set("adj-exposure", a.exposure_s ? +(a.exposure_s * 1000).toFixed(3) : "");
  $("save-name").placeholder = S.snap && S.snap.config_path ? S.snap.config_path : `${S.snap ? S.snap.data_dir : ""}/lasersurf.toml`;
}

function showFrame(h, payload) {
  const url = URL.createObjectURL(new Blob([payload], { type: "image/jpeg" }));
  const img = $("adjust-img");
  img.onload = () => { if (S.frameUrl) URL.revokeObjectURL(S.frameUrl); S.frameUrl = url; };
  img.src = url;
  img.dataset.width = h.width; img.dataset.height = h.height;
  S.frames += 1;
  $("figures").textContent = h.lines.join("\n");
  $("fps").textContent = h.fps ? `${h.fps.toFixed(1)} frames/s` : "- frames/s";
  $("frame-seq").textContent = `frame ${h.seq}`;
  $("frame-seq").dataset.seq = h.seq;
  $("figures").dataset.rows = h.figures.rows;
}

let adjustTimer = null;
function adjust(body, delay) {
  clearTimeout(adjustTimer);
  adjustTimer = setTimeout(() => post("/api/adjust", body).then(fillAdjust).catch(() => {}), delay || 0);
}

function adjustEvents() {
  const det = (key, value) => adjust({ detection: { [key]: value } });
  $("adj-laser").addEventListener("change", () => adjust({ laser: Number($("adj-laser").value) }));
  $("adj-background").addEventListener("change", () => adjust({ background: $("adj-background").value }));
  $("adj-channel").addEventListener("change", () => det("channel", $("adj-channel").value));
  $("adj-method").addEventListener("change", () => det("method", $("adj-method").value));
  $("adj-threshold").addEventListener("input", () => {
    $("adj-threshold-n").value = $("adj-threshold").value;
    adjust({ detection: { threshold: Number($("adj-threshold").value) } }, 120);
  });
  $("adj-threshold-n").addEventListener("change", () => det("threshold", Number($("adj-threshold-n").value)));
  $("adj-otsu").addEventListener("change", () => det("otsu", $("adj-otsu").checked));
  $("adj-minw").addEventListener("change", () => det("min_width", Number($("adj-minw").value)));
  $("adj-maxw").addEventListener("change", () => det("max_width", Number($("adj-maxw").value)));
  $("roi-apply").addEventListener("click", () => det("roi", ["roi-r0", "roi-r1", "roi-c0", "roi-c1"].map((id) => Number($(id).value))));
  $("roi-clear").addEventListener("click", () => det("roi", null));
  $("adj-mask").addEventListener("change", () => adjust({ mask_to_crop: $("adj-mask").checked }));
  ["crop-d", "crop-h", "crop-z"].forEach((id) => $(id).addEventListener("change", () => adjust({ crop: {
    diameter: Number($("crop-d").value), height: Number($("crop-h").value), z_min: Number($("crop-z").value) } })));
  $("adj-exposure-apply").addEventListener("click", () =>
    adjust({ exposure_s: $("adj-exposure").value ? Number($("adj-exposure").value) / 1000 : null }));
  $("save").addEventListener("click", async () => {
    const name = $("save-name").value.trim();
    const r = await post("/api/config/save", name ? { name } : {});
    $("saved").textContent = `saved to ${r.path}: lasersurf scan --config ${r.path} ...`;
    toast(`saved to ${r.path}`, "info");
  });
  // drag a rectangle on the image: the ROI, in image pixels
  const wrap = $("adjust-wrap"), box = $("roi-box"), img = $("adjust-img");
  let start = null;
  const at = (e) => { const r = img.getBoundingClientRect(); return [e.clientX - r.left, e.clientY - r.top, r]; };
  wrap.addEventListener("mousedown", (e) => { if (!S.control) return; start = at(e); e.preventDefault(); });
  window.addEventListener("mousemove", (e) => {
    if (!start) return;
    const [x, y] = at(e);
    box.hidden = false;
    Object.assign(box.style, { left: `${Math.min(x, start[0])}px`, top: `${Math.min(y, start[1])}px`,
      width: `${Math.abs(x - start[0])}px`, height: `${Math.abs(y - start[1])}px` });
  });
  window.addEventListener("mouseup", (e) => {
    if (!start) return;
    const [x, y, r] = at(e);
    const sx = Number(img.dataset.width) / r.width, sy = Number(img.dataset.height) / r.height;
    const c0 = Math.round(Math.min(x, start[0]) * sx), c1 = Math.round(Math.max(x, start[0]) * sx);
    const r0 = Math.round(Math.min(y, start[1]) * sy), r1 = Math.round(Math.max(y, start[1]) * sy);
    start = null; box.hidden = true;
    if (c1 - c0 > 4 && r1 - r0 > 4) det("roi", [r0, r1, c0, c1]);
  });
}

// ---------------------------------------------------------------- scan

function fillScanForm(m) {
  $("scan-steps").value = m.plan.steps;
  $("scan-lasers").textContent = `lasers ${m.plan.lasers.join(", ")}, ${m.plan.background ? "with" : "no"} background frames`;
  S.viewer.setPlatform(m.adjust.crop.diameter / 2);
}

function showProgress(p) {
  if (p.captures) { $("progress").max = p.captures; $("progress").value = p.events; }
  $("events").textContent = p.events; $("captures").textContent = p.captures;
  if (p.step !== undefined) $("step").textContent = `${p.step + 1} / ${p.steps}`;
  $("points").textContent = p.total;
  if (p.phase === "processing") $("job-state").textContent = "captured; reconstructing and fitting...";
}

function showJob(job) {
  S.job = job;
  const st = $("job-state");
  $("scan-stop").disabled = !S.control || !job || !["running", "stopping"].includes(job.state) || job.kind === "replay";
  $("scan-resume").disabled = !S.control || !job || !job.resumable;
  $("scan-start").disabled = !S.control || (job && ["running", "stopping"].includes(job.state));
  if (!job) return;
  if (S.lastJob !== `${job.kind}/${job.name}`) { // a new job: a new cloud
    S.lastJob = `${job.kind}/${job.name}`;
    if (job.state === "running") S.viewer.clear();
    $("result").hidden = true;
  }
  st.textContent = `${job.kind} ${job.name}: ${job.state}${job.message ? " - " + job.message : ""}`;
  st.className = `state ${job.state}`;
  st.dataset.state = job.state;
  showProgress(job.progress);
  if (job.state === "done") showResult(job);
}

async function showResult(job) {
  $("result").hidden = false;
  $("preview").src = `/api/files/${job.name}/preview.png?t=${Date.now()}`;
  $("preview-link").href = `/api/files/${job.name}/preview.png`;
  const r = job.report || {}, scan = r.scan || {}, fit = (r.fit || {}).final || {}, acc = r.accuracy;
  const rows = [];
  const ppl = scan.points_per_laser || {};
  rows.push(["captures", scan.events], ["points", Object.entries(ppl).map(([k, v]) => `laser ${k}: ${v}`).join(", ")]);
  if (scan.grid) rows.push(["grid", `${scan.grid.rows} x ${scan.grid.cols}${scan.grid.periodic ? ", periodic" : ""}`]);
  if (fit.patches !== undefined) {
    rows.push(["patches", fit.patches], ["max error", `${fmt(fit.max_error)} mm`], ["rms error", `<= ${fmt(fit.rms_bound)} mm`]);
    if (fit.g1_max_angle_deg !== undefined) rows.push(["G1 angle", `<= ${fmt(fit.g1_max_angle_deg)} deg`]);
  }
  if (acc) rows.push(["cloud to truth", `RMS ${fmt(acc.cloud.rms)} mm, max ${fmt(acc.cloud.max)} mm`],
                     ["surface to truth", `RMS ${fmt(acc.surface.rms)} mm, max ${fmt(acc.surface.max)} mm`]);
  const secs = scan.seconds || {};
  rows.push(["seconds", Object.entries(secs).map(([k, v]) => `${k} ${fmt(v)}`).join(", ")]);
  $("figures-table").innerHTML = rows.map(([k, v]) => `<tr><td>${k}</td><td>${v}</td></tr>`).join("");
  const warnings = [...(r.warnings || []), ...((r.fit || {}).warnings || []), ...(scan.processing_errors || [])];
  if (fit.unaccepted) warnings.push(`${fit.unaccepted} squares accepted at minimum size above the threshold`);
  $("warnings").innerHTML = warnings.length ? warnings.map((w) => `<li>${esc(typeof w === "string" ? w : JSON.stringify(w))}</li>`).join("")
    : "<li class=muted>no warnings</li>";
  const files = await get(`/api/outputs/${job.name}`);
  $("downloads").innerHTML = files.map((f) =>
    `<li><a href="/api/files/${job.name}/${f.path}" download>${esc(f.path)}</a> <span class="muted">${size(f.bytes)}</span></li>`).join("")
    + `<li><a href="/api/session/${job.name}.zip" download>session (zip, with frames)</a></li>`;
}

function scanEvents() {
  $("scan-start").addEventListener("click", () => {
    const body = { steps: Number($("scan-steps").value) };
    if ($("scan-name").value.trim()) body.name = $("scan-name").value.trim();
    S.viewer.clear();
    post("/api/scan/start", body).then(showJob).catch(() => {});
  });
  $("scan-stop").addEventListener("click", () => post("/api/scan/stop", {}).then(showJob).catch(() => {}));
  $("scan-resume").addEventListener("click", () => {
    if (!S.job) return;
    S.viewer.clear();
    post("/api/scan/resume", { name: S.job.name, confirm_reset: $("confirm-reset").checked }).then(showJob).catch(() => {});
  });
  $("colour-mode").addEventListener("change", () => S.viewer.setMode($("colour-mode").value));
  $("point-size").addEventListener("input", () => { S.viewer.pointSize = Number($("point-size").value); S.viewer.dirty = true; });
  $("view-reset").addEventListener("click", () => S.viewer.resetView());
}

// ---------------------------------------------------------------- sessions

async function loadSessions() {
  const list = await get("/api/sessions");
  const box = $("sessions-list");
  if (!list.length) { box.innerHTML = `<p class="muted">no sessions yet in ${esc(S.snap.data_dir)}</p>`; return; }
  box.innerHTML = list.map((s) => `<div class="session" data-name="${esc(s.name)}">
      <h3>${esc(s.name)} <span class="muted">${s.complete ? "complete" : "incomplete"}</span></h3>
      <pre>${esc(s.lines.join("\n"))}</pre>
      <div class="row"><button data-replay="${esc(s.name)}">Replay</button>
        ${s.complete ? "" : `<button data-resume="${esc(s.name)}">Resume</button>`}</div>
      <div class="outputs">${s.outputs.map((f) => `<a href="/api/files/${esc(s.name)}/${esc(f.path)}" download>${esc(f.path)}</a>`).join("")}</div>
    </div>`).join("");
  box.querySelectorAll("[data-replay]").forEach((b) => b.addEventListener("click", () => {
    const body = { name: b.dataset.replay, options: $("replay-options").value };
    if ($("replay-threshold").value) body.threshold = Number($("replay-threshold").value);
    S.viewer.clear();
    post("/api/replay", body).then((job) => { showJob(job); location.hash = "#scan"; }).catch(() => {});
  }));
  box.querySelectorAll("[data-resume]").forEach((b) => b.addEventListener("click", () => {
    S.viewer.clear();
    post("/api/scan/resume", { name: b.dataset.resume, confirm_reset: $("confirm-reset").checked })
      .then((job) => { showJob(job); location.hash = "#scan"; }).catch(() => {});
  }));
  showRole();
}

// ---------------------------------------------------------------- small things

function fmt(v) { return typeof v === "number" ? (Math.abs(v) >= 100 ? v.toFixed(0) : v.toPrecision(3)) : String(v); }
function size(n) { return n > 1e6 ? `${(n / 1e6).toFixed(1)} MB` : n > 1e3 ? `${(n / 1e3).toFixed(0)} kB` : `${n} B`; }
function esc(s) { return String(s).replace(/[&<>"']/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" }[c])); }

window.addEventListener("load", () => {
  S.viewer = new PointViewer($("viewer"));
  rigEvents(); adjustEvents(); scanEvents();
  $("sessions-refresh").addEventListener("click", loadSessions);
  $("take-control").addEventListener("click", () => send({ op: "control" }));
  window.addEventListener("hashchange", () => showPage(location.hash.slice(1)));
  showPage(location.hash.slice(1) || "rig");
  connect();
});
