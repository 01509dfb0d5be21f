/* ordertrack page: 1. the video (preview, ROI, upload and tracking) and 2. its speed result and frames. */
import { $, fmtBytes, fmtNum, fmtSpeed, PREVIEW_HEAD_BYTES, showProblem, speedVal, state, unitLabel } from "./page.js";
import { api, ApiProblem, followJob, getJSON, xhrSend } from "./api.js";
import { extent, linePlot, setupCanvas } from "./plots.js";
import { fillSpeedJobs, refreshJobs } from "./app.js";

// ---------------------------------------------------------------- 1. video: preview and ROI
export function setFile(file) {
  const section = $("#video-section");
  showProblem(section, null);
  state.file = file;
  state.preview = null;
  refreshStart();
  $("#roi-auto").disabled = true;
  $("#preview-figure").hidden = true;
  if (!file) return;
  loadPreview(file).catch((e) => {
    resetBar("#upload-progress", "#upload-text");
    $("#preview-status").textContent = `${file.name}: no preview`;
    $("#roi-source").textContent = "No preview.";
    showProblem(section, e);
  });
}

export function resetBar(bar, text) { $(bar).value = 0; $(bar).max = 1; $(text).textContent = ""; }

export async function loadPreview(file) {
  const status = $("#preview-status");
  status.textContent = `${file.name} (${fmtBytes(file.size)}): decoding the first frame…`;
  resetBar("#upload-progress", "#upload-text");
  resetBar("#track-progress", "#track-text");
  const headers = {
    "Content-Type": "application/octet-stream",
    "Content-Disposition": `attachment; filename*=UTF-8''${encodeURIComponent(file.name)}`,
  };
  const progress = (done, total) => {
    const bar = $("#upload-progress");
    bar.max = total || file.size; bar.value = done;
    $("#upload-text").textContent = `preview: ${fmtBytes(done)} of ${fmtBytes(total || file.size)}`;
  };
  let preview;
  if (file.size > PREVIEW_HEAD_BYTES) {
    try {
      preview = await xhrSend("POST", "/v1/videos/preview", file.slice(0, PREVIEW_HEAD_BYTES), headers, progress);
    } catch (e) {
      if (e.status !== 422) throw e; // index at the end of the file: send all of it
    }
  }
  if (!preview) preview = await xhrSend("POST", "/v1/videos/preview", file, headers, progress);
  $("#upload-text").textContent = "";
  $("#upload-progress").value = 0;
  if (state.file !== file) return; // another file was chosen meanwhile
  state.preview = preview;
  const img = new Image();
  await new Promise((res, rej) => { img.onload = res; img.onerror = () => rej(new ApiProblem({ title: "Preview", detail: "the preview image cannot be shown" })); img.src = preview.image; });
  state.previewImg = img;
  status.textContent = `${file.name} · ${preview.width}×${preview.height} · ${preview.fps.toFixed(2)} fps · ` +
    `${preview.n_frames} frames (${preview.duration_s.toFixed(1)} s) · ${preview.codec}`;
  $("#roi-size").value = preview.auto_roi ? preview.auto_roi.size : preview.default_size;
  $("#roi-x").max = preview.width - 1;
  $("#roi-y").max = preview.height - 1;
  if (preview.auto_roi) {
    useAutoRoi();
  } else {
    $("#roi-x").value = ""; $("#roi-y").value = "";
    state.roiSource = "none";
    $("#roi-source").textContent = `No automatic ROI: ${preview.auto_roi_error || "nothing turns"}. Click the screw head.`;
  }
  $("#roi-auto").disabled = !preview.auto_roi;
  $("#preview-figure").hidden = false;
  refreshStart();
  drawPreview();
}

/** A centre to track about is set (automatic, clicked, keyed or typed). */
export function centreSet() {
  return Number.isFinite(parseFloat($("#roi-x").value)) && Number.isFinite(parseFloat($("#roi-y").value));
}

/** Start only with a video and a centre: without one the job could only fail. */
export function refreshStart() {
  const start = $("#track-start");
  start.disabled = !state.preview || !centreSet();
  const hint = $("#track-start-hint");
  if (hint) hint.hidden = !(state.preview && !centreSet());
}

export function useAutoRoi() {
  const p = state.preview;
  if (!p || !p.auto_roi) return;
  $("#roi-x").value = p.auto_roi.center_x.toFixed(1);
  $("#roi-y").value = p.auto_roi.center_y.toFixed(1);
  $("#roi-size").value = p.auto_roi.size;
  state.roiSource = "auto";
  $("#roi-source").textContent = "Automatic ROI (rotation centre found where the video first shows something turning). Click to change it.";
  drawPreview();
}

export function currentRoi() {
  const x = parseFloat($("#roi-x").value), y = parseFloat($("#roi-y").value), s = parseInt($("#roi-size").value, 10);
  return { x: isFinite(x) ? x : null, y: isFinite(y) ? y : null, size: isFinite(s) ? s : null };
}

export function drawPreview() {
  const p = state.preview, img = state.previewImg, canvas = $("#preview-canvas");
  if (!p || !img) return;
  const cssW = canvas.clientWidth || 800;
  canvas.style.height = `${Math.round(cssW * p.height / p.width)}px`;
  const { ctx, w, h } = setupCanvas(canvas);
  ctx.drawImage(img, 0, 0, w, h);
  const k = w / p.width; // css px per video px
  const square = (cx, cy, size, color, dash, width) => {
    ctx.save();
    ctx.strokeStyle = color; ctx.lineWidth = width; ctx.setLineDash(dash);
    const half = size / 2;
    ctx.strokeRect((cx + 0.5 - half) * k, (cy + 0.5 - half) * k, size * k, size * k);
    ctx.restore();
  };
  if (p.auto_roi && state.roiSource !== "auto") square(p.auto_roi.center_x, p.auto_roi.center_y, p.auto_roi.size, "rgba(80,220,120,0.9)", [6, 4], 1.5);
  const roi = currentRoi();
  if (roi.x != null && roi.y != null && roi.size) {
    square(roi.x, roi.y, roi.size, "#ffd400", [], 2);
    const cx = (roi.x + 0.5) * k, cy = (roi.y + 0.5) * k;
    ctx.strokeStyle = "#ffd400"; ctx.lineWidth = 1.5;
    ctx.beginPath(); ctx.moveTo(cx - 9, cy); ctx.lineTo(cx + 9, cy); ctx.moveTo(cx, cy - 9); ctx.lineTo(cx, cy + 9); ctx.stroke();
    ctx.font = "12px system-ui, sans-serif"; ctx.fillStyle = "#ffd400";
    ctx.fillText(`ROI ${roi.size} px`, (roi.x + 0.5 - roi.size / 2) * k, (roi.y + 0.5 - roi.size / 2) * k - 5);
  }
}

export function setRoiFromClick(ev) {
  const p = state.preview, canvas = $("#preview-canvas");
  if (!p) return;
  const rect = canvas.getBoundingClientRect();
  const x = ((ev.clientX - rect.left) / rect.width) * p.width - 0.5;
  const y = ((ev.clientY - rect.top) / rect.height) * p.height - 0.5;
  $("#roi-x").value = Math.min(Math.max(x, 0), p.width - 1).toFixed(1);
  $("#roi-y").value = Math.min(Math.max(y, 0), p.height - 1).toFixed(1);
  state.roiSource = "click";
  $("#roi-source").textContent = "ROI centred where you clicked.";
  refreshStart();
  drawPreview();
}

export function nudgeRoi(ev) {
  const d = { ArrowLeft: [-1, 0], ArrowRight: [1, 0], ArrowUp: [0, -1], ArrowDown: [0, 1] }[ev.key];
  if (!d || !state.preview) return;
  ev.preventDefault();
  const step = ev.shiftKey ? 10 : 1, roi = currentRoi();
  const x = (roi.x ?? state.preview.width / 2) + d[0] * step, y = (roi.y ?? state.preview.height / 2) + d[1] * step;
  $("#roi-x").value = x.toFixed(1);
  $("#roi-y").value = y.toFixed(1);
  state.roiSource = "keys";
  $("#roi-source").textContent = `ROI centre ${x.toFixed(1)}, ${y.toFixed(1)}.`;
  refreshStart();
  drawPreview();
}

// ---------------------------------------------------------------- 1. video: upload and track
export async function startTracking(ev) {
  ev.preventDefault();
  const section = $("#video-section");
  const file = state.file;
  if (!file) return;
  showProblem(section, null);
  const q = new URLSearchParams();
  const roi = currentRoi();
  if (roi.x != null && roi.y != null) { q.set("center_x", roi.x); q.set("center_y", roi.y); }
  if (roi.size) q.set("size", roi.size);
  q.set("method", $("#opt-method").value);
  const symmetry = parseInt($("#opt-symmetry").value, 10);
  if (symmetry > 0) q.set("symmetry", symmetry);
  const rpmMin = parseFloat($("#opt-rpm-min").value), rpmMax = parseFloat($("#opt-rpm-max").value);
  if (isFinite(rpmMin) !== isFinite(rpmMax)) {
    showProblem(section, { title: "Speed range incomplete", detail: "give both ends of the speed range (rpm), or neither" });
    return;
  }
  if (isFinite(rpmMin)) { q.set("rpm_min", rpmMin); q.set("rpm_max", rpmMax); }
  q.set("profile", $("#opt-profile").value);
  q.set("stages", $("#opt-stages").value);
  const readout = parseFloat($("#opt-readout").value);
  if (readout > 0) q.set("readout_s", readout);
  const seed = parseInt($("#opt-seed").value, 10);
  if (seed > 0) q.set("seed", seed);
  const overlay = $("#opt-overlay").checked;
  if (overlay) q.set("overlay", "true");
  const start = $("#track-start");
  start.disabled = true;
  resetBar("#track-progress", "#track-text");
  try {
    const bar = $("#upload-progress");
    const job = await xhrSend("POST", `/v1/videos?${q}`, file, {
      "Content-Type": file.type && file.type.startsWith("video/") ? file.type : "application/octet-stream",
      "Content-Disposition": `attachment; filename*=UTF-8''${encodeURIComponent(file.name)}`,
    }, (done, total) => {
      bar.max = total || file.size; bar.value = done;
      $("#upload-text").textContent = `${fmtBytes(done)} of ${fmtBytes(total || file.size)}`;
    });
    bar.max = 1; bar.value = 1;
    $("#upload-text").textContent = `${fmtBytes(file.size)} uploaded`;
    if (overlay) state.overlayJobs.add(job.id);
    await trackJob(job);
  } catch (e) {
    showProblem(section, e);
  } finally {
    refreshStart();
  }
}

export async function trackJob(job) {
  const section = $("#video-section");
  state.trackJob = job;
  const abort = new AbortController();
  state.trackAbort = abort;
  const cancel = $("#track-cancel");
  cancel.hidden = false;
  cancel.dataset.jobId = job.id;
  refreshJobs();
  const bar = $("#track-progress"), text = $("#track-text");
  text.textContent = `job ${job.id.slice(0, 8)} ${job.status}`;
  try {
    const final = await followJob(job.id, (p) => {
      bar.max = Math.max(1, p.total); bar.value = p.done;
      text.textContent = `${p.status}: ${p.done} / ${p.total} frames`;
    }, abort.signal);
    cancel.hidden = true;
    text.textContent = `${final.status}: ${final.progress.done} / ${final.progress.total} frames`;
    if (final.status === "succeeded") {
      bar.max = 1; bar.value = 1;
      const result = await getJSON(`/v1/jobs/${job.id}/result`);
      state.preferSpeedJob = job.id;
      showIas(final, result);
      $("#speed-section").scrollIntoView({ behavior: "smooth", block: "start" });
    } else if (final.status === "failed") {
      showProblem(section, final.error || { title: "Job failed", detail: "the job failed" });
    } else {
      showProblem(section, { title: "Job cancelled", detail: `job ${job.id} was cancelled` });
    }
  } catch (e) {
    if (e.name !== "AbortError") showProblem(section, e);
  } finally {
    cancel.hidden = true;
    refreshJobs();
  }
}

// ---------------------------------------------------------------- 2. speed result
export const COLORS = { rec: "#1f4e9c", diff: "#e07b00", hilb: "#2a9d4b", corr: "#8e44ad", unconfirmed: "#a4acb6" };

/** The tracking verdict of a video job: its status's ``quality`` (the result's meta.quality for
 * an older server); null when there is none. */
export function qualityOf(job, result) {
  return (job && job.quality) || (result && result.meta && result.meta.quality) || null;
}

const sentence = (text) => (text ? text.charAt(0).toUpperCase() + text.slice(1) : text);

/** ", median speeds from A s to B s": the stretch the candidates describe (meta.ambiguity.candidates_t_s). */
function spanText(span) {
  return Array.isArray(span) && span.length === 2 && span.every(Number.isFinite)
    ? `; median speeds from ${span[0].toFixed(1)} s to ${span[1].toFixed(1)} s` : "";
}

/** The banner over the speed result: a warning for a degraded track, an error for an unusable one;
 * with ``ambiguity`` (a blade alias left open, meta.ambiguity) the candidate speeds. */
export function showQuality(quality, ambiguity) {
  const box = $("#quality-banner");
  const cand = $(".quality-candidates", box);
  const c = ambiguity && ambiguity.candidates_rpm && ambiguity.candidates_rpm.length ? ambiguity.candidates_rpm : null;
  cand.hidden = !c;
  cand.textContent = c
    ? `A ${ambiguity.symmetry}-fold pattern: the speed is one of ${c.slice(0, 8).map((v) => `${v > 0 ? "+" : ""}${Math.sign(v) * Math.round(Math.abs(v))}`).join(", ")}` +
      (c.length > 8 ? ` or ${c.length - 8} more` : "") + " rpm " +
      "(counter-clockwise positive" + spanText(ambiguity.candidates_t_s) +
      "). Give a speed range under Tracking and start again to settle it."
    : "";
  const verdict = quality && quality.verdict;
  if (verdict !== "degraded" && verdict !== "unusable") {
    box.hidden = true;
    box.className = "quality-banner";
    delete box.dataset.verdict;
    return;
  }
  const pct = Math.round(100 * (quality.valid_fraction || 0));
  box.className = `quality-banner ${verdict}`;
  box.dataset.verdict = verdict;
  box.setAttribute("role", verdict === "unusable" ? "alert" : "status");
  $(".quality-title", box).textContent = verdict === "unusable"
    ? "Unusable video: no speed could be confirmed"
    : c ? "Speed known only up to a blade alias: no sample is confirmed"
      : `Partly confirmed speed: ${pct} % of the speed samples are valid`;
  $(".quality-detail", box).textContent = verdict === "unusable"
    ? "The job finished, but this video gives no speed that can be trusted. Why:"
    : "Use the coloured parts of the curve only; grey parts are measured but not confirmed. Why:";
  const reasons = (quality.reasons && quality.reasons.length) ? quality.reasons : ["no reason given (see meta.quality in the result JSON)"];
  $(".quality-reasons", box).replaceChildren(...reasons.map((r) => {
    const li = document.createElement("li");
    li.textContent = sentence(r);
    return li;
  }));
  box.hidden = false;
}

export function iasStats(ias) {
  const vals = [];
  ias.rev_per_s.forEach((v, i) => { if (v != null && isFinite(v) && ias.valid[i]) vals.push(v); });
  const mean = vals.length ? vals.reduce((a, b) => a + b, 0) / vals.length : null;
  return {
    mean, min: vals.length ? Math.min(...vals) : null, max: vals.length ? Math.max(...vals) : null,
    nValid: vals.length,
  };
}

export function showIas(job, result) {
  state.ias = { job, result };
  state.frameIndex = 0;
  const section = $("#speed-section");
  section.hidden = false;
  showProblem(section, null);
  $("#speed-job").textContent = `job ${job.id}`;
  section.dataset.jobId = job.id;
  $("#dl-overlay").hidden = !(job.overlay || state.overlayJobs.has(job.id));  // the job says so, after a reload too
  showQuality(qualityOf(job, result), result && result.meta ? result.meta.ambiguity : null);
  const n = result.frames.length;
  const slider = $("#frame-slider");
  slider.max = Math.max(0, n - 1);
  slider.value = 0;
  renderIas();
  showFrame(0);
  fillSpeedJobs();
}

export function renderIas() {
  if (!state.ias) return;
  const { result } = state.ias;
  const ias = result.ias, meta = result.meta;
  // invalid samples (ias.valid, methods.*.valid false) are never drawn in colour: a method's
  // unconfirmed samples are drawn grey underneath, so what was measured but not confirmed shows
  const masked = (a, valid) => a.map((v, i) => (valid && valid[i] === false ? null : speedVal(v)));
  const unconfirmed = (a, valid) => a.map((v, i) => (valid && valid[i] === false ? speedVal(v) : null));
  const rec = ias.recommended || "differencing";
  const dif = ias.methods.differencing, hil = ias.methods.hilbert, cor = ias.methods.correlation;
  const recommended = { key: "recommended", x: ias.t_s, y: masked(ias.rev_per_s, ias.valid), color: COLORS.rec, width: 2.5, label: `recommended: ${rec}` };
  const series = [
    recommended,
    { key: "differencing", x: ias.t_s, y: masked(dif.rev_per_s, dif.valid), color: COLORS.diff, width: 1, alpha: 0.85, label: "differencing" },
    { key: "hilbert", x: ias.t_s, y: masked(hil.rev_per_s, hil.valid), color: COLORS.hilb, width: 1, alpha: 0.85, label: "Hilbert" },
  ];
  if (cor) series.push({ key: "correlation", x: ias.t_s, y: masked(cor.rev_per_s, cor.valid), color: COLORS.corr, width: 1, alpha: 0.85, label: "image rotation" });
  // grey: the differencing estimate (what the recommended one is built on) where it is not confirmed;
  // drawn with the neighbouring samples so that an isolated invalid sample is still a visible segment
  const greyY = unconfirmed(dif.rev_per_s, ias.valid).map((v, i, a) => {
    if (v != null) return v;
    const near = (a[i - 1] != null || a[i + 1] != null) && ias.valid[i];
    return near ? speedVal(dif.rev_per_s[i]) : null;
  });
  const nGrey = ias.valid.filter((v) => !v).length;
  const grey = { key: "unconfirmed", x: ias.t_s, y: greyY, color: COLORS.unconfirmed, width: 1.5, alpha: 0.9, label: `not confirmed (${nGrey} samples)` };
  // (the recommended curve is drawn last, over the method it is built on: switch it off to see that one)
  const shown = (s) => !state.hiddenSeries.has(s.key);
  // the y range follows the recommended estimate (a method's outliers are clipped, not zoomed out to);
  // with nothing confirmed, it follows the grey curve
  const nRec = recommended.y.filter((v) => v != null && isFinite(v)).length;
  const yRange = nRec >= 2 ? extent([recommended.y], 0.12) : undefined;
  const canvas = $("#ias-canvas");
  const drawn = (nGrey ? [grey, ...series.slice(1), series[0]] : [...series.slice(1), series[0]]).filter(shown);
  linePlot(canvas, { series: drawn, xLabel: "time (s)", yLabel: `speed (${unitLabel()})`, yRange });
  canvas._plot.series = series;
  canvas.setAttribute("aria-label", `Shaft speed in ${unitLabel()} versus time over ${meta.n_frames} frames: ` +
    `recommended estimate (${rec}), differencing and Hilbert methods` + (cor ? ", the image's own rotation" : "") +
    (nGrey ? `; ${nGrey} of ${ias.t_s.length} samples not confirmed (grey)` : ""));
  if (nGrey) series.push(grey); // in the legend
  // the legend is also the switch of each curve
  $("#ias-legend").replaceChildren(...series.map((s) => {
    const li = document.createElement("li");
    const sw = document.createElement("span");
    sw.className = "sw"; sw.style.background = s.color; sw.style.height = s.width > 2 ? "0.35rem" : "0.2rem";
    const label = document.createElement("label");
    const box = document.createElement("input");
    box.type = "checkbox"; box.dataset.series = s.key; box.checked = shown(s);
    label.append(box, sw, document.createTextNode(s.label));
    li.append(label);
    return li;
  }));
  const flagged = result.frames.some((f) => f.flags && f.flags.length);
  $("#frame-flagged").disabled = !flagged;
  $("#frame-flagged").title = flagged ? "" : "no frame of this job is flagged";
  const st = iasStats(ias);
  const u = unitLabel();
  const rows = [
    ["mean", `Mean speed (${u})`, fmtSpeed(speedVal(st.mean))],
    ["min", `Minimum (${u})`, fmtSpeed(speedVal(st.min))],
    ["max", `Maximum (${u})`, fmtSpeed(speedVal(st.max))],
    ["verdict", "Verdict", (qualityOf(state.ias.job, result) || {}).verdict || "–"],
    ["valid", "Valid samples", `${st.nValid} / ${ias.t_s.length}`],
    ["frames", "Frames", `${meta.n_frames}`],
    ["fps", "Frame rate (fps)", meta.fps_nominal.toFixed(2)],
    ["video", "Video", `${meta.width}×${meta.height}`],
    ["roi", "ROI centre, size (px)", `${meta.roi.center_x.toFixed(1)}, ${meta.roi.center_y.toFixed(1)}, ${meta.roi.size}`],
    ["flagged", "Flagged frames", `${meta.n_flagged}`],
    ["tracked_by", "Tracked by", meta.method ? meta.method + (meta.method_reason ? ` (${meta.method_reason})` : "") : "–"],
    ["method", "Recommended method", rec],
    ["elapsed", "Tracking time (s)", meta.elapsed_s.toFixed(1)],
  ];
  $("#ias-summary").replaceChildren(...rows.flatMap(([key, label, value]) => {
    const dt = document.createElement("dt"); dt.textContent = label;
    const dd = document.createElement("dd"); dd.textContent = value; dd.dataset.stat = key;
    return [dt, dd];
  }));
}

export function iasCsv(result) {
  const ias = result.ias;
  const f = (v) => (v == null ? "" : String(v));
  const lines = ["t_s,rev_per_s,rpm,valid,differencing_rev_per_s,hilbert_rev_per_s"];
  for (let i = 0; i < ias.t_s.length; i++) {
    lines.push([ias.t_s[i], f(ias.rev_per_s[i]), f(ias.rpm[i]), ias.valid[i] ? 1 : 0,
      f(ias.methods.differencing.rev_per_s[i]), f(ias.methods.hilbert.rev_per_s[i])].join(","));
  }
  return lines.join("\n") + "\n";
}

/** The frame nearest time ``t_s`` of the speed plot (a sample per frame, at its angle's time). */
export function frameAtTime(result, t_s) {
  const t = result.ias.t_s;
  let best = 0;
  for (let i = 1; i < t.length; i++) if (Math.abs(t[i] - t_s) < Math.abs(t[best] - t_s)) best = i;
  return Math.min(best, result.frames.length - 1);
}

/** The next flagged frame after ``from`` (wrapping round), or -1 when none is flagged. */
export function nextFlagged(result, from) {
  const n = result.frames.length;
  for (let k = 1; k <= n; k++) {
    const i = (from + k) % n;
    if (result.frames[i].flags && result.frames[i].flags.length) return i;
  }
  return -1;
}

export function cropFor(cx, cy, size, width, height) {
  size = Math.min(size, width, height);
  let x0 = Math.round(cx - (size - 1) / 2), y0 = Math.round(cy - (size - 1) / 2);
  x0 = Math.min(Math.max(x0, 0), width - size);
  y0 = Math.min(Math.max(y0, 0), height - size);
  return { x0, y0, size };
}

export async function showFrame(i) {
  if (!state.ias) return;
  const { job, result } = state.ias;
  const frames = result.frames;
  if (!frames.length) return;
  i = Math.min(Math.max(i, 0), frames.length - 1);
  state.frameIndex = i;
  $("#frame-slider").value = i;
  const fr = frames[i];
  $("#frame-label").textContent = `frame ${fr.index + 1} of ${result.meta.n_frames}`;  // counted from 1, as the total
  const token = ++state.frameToken;
  const roi = result.meta.roi;
  let crop = cropFor(roi.center_x, roi.center_y, roi.size, result.meta.width, result.meta.height);
  let bitmap = null;
  try {
    const q = new URLSearchParams({ center_x: roi.center_x, center_y: roi.center_y, size: roi.size });
    const r = await api(`/v1/jobs/${job.id}/frames/${fr.index}?${q}`);
    const x0 = parseInt(r.headers.get("x-crop-x0"), 10), y0 = parseInt(r.headers.get("x-crop-y0"), 10);
    const sz = parseInt(r.headers.get("x-crop-size"), 10);
    if (isFinite(x0) && isFinite(y0) && isFinite(sz)) crop = { x0, y0, size: sz };
    bitmap = await createImageBitmap(await r.blob());
  } catch (e) {
    if (token === state.frameToken) $("#frame-info").textContent = e.title ? `${e.title}: ${e.detail}` : String(e);
  }
  if (token !== state.frameToken) return;
  const canvas = $("#frame-canvas");
  const side = 320, dpr = window.devicePixelRatio || 1;
  canvas.width = side * dpr; canvas.height = side * dpr;
  const ctx = canvas.getContext("2d");
  ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  ctx.fillStyle = "#111"; ctx.fillRect(0, 0, side, side);
  const k = side / crop.size;
  if (bitmap) { ctx.imageSmoothingEnabled = false; ctx.drawImage(bitmap, 0, 0, side, side); }
  const P = (x, y) => [(x - crop.x0 + 0.5) * k, (y - crop.y0 + 0.5) * k];
  const hex = (hx, color) => {
    if (!hx) return;
    ctx.strokeStyle = color; ctx.lineWidth = 1.6;
    ctx.beginPath();
    for (let j = 0; j <= 6; j++) {
      const a = hx.theta + (j % 6) * Math.PI / 3;
      const [px, py] = P(hx.x + hx.r * Math.cos(a), hx.y - hx.r * Math.sin(a));
      if (j) ctx.lineTo(px, py); else ctx.moveTo(px, py);
    }
    ctx.stroke();
    const [cx, cy] = P(hx.x, hx.y);
    ctx.fillStyle = color; ctx.beginPath(); ctx.arc(cx, cy, 2.5, 0, 2 * Math.PI); ctx.fill();
  };
  hex(fr.outer, "#e0312b");
  hex(fr.inner, "#d23fd2");
  if (fr.inner && fr.angle_rad != null) {
    const [vx, vy] = P(fr.inner.x + fr.inner.r * Math.cos(fr.angle_rad), fr.inner.y - fr.inner.r * Math.sin(fr.angle_rad));
    const [cx, cy] = P(fr.inner.x, fr.inner.y);
    ctx.strokeStyle = "#1e73ff"; ctx.lineWidth = 1.5;
    ctx.beginPath(); ctx.moveTo(cx, cy); ctx.lineTo(vx, vy); ctx.stroke();
    ctx.fillStyle = "#1e73ff"; ctx.beginPath(); ctx.arc(vx, vy, 4.5, 0, 2 * Math.PI); ctx.fill();
  }
  // the tracked angle keeps counting turns: shown within one turn, with the turn it is in
  const total = fr.angle_rad == null ? null : Math.round(fr.angle_rad * 1800 / Math.PI) / 10;  // deg, 0.1 deg
  const deg = total == null ? "–" : `${(((total % 360) + 360) % 360).toFixed(1)}° (turn ${Math.floor(total / 360)})`;
  const fit = fr.fitness || {};
  $("#frame-info").textContent = `t = ${fr.t_s.toFixed(3)} s · angle ${deg} · fitness outer ${fmtNum(fit.outer, 3)}` +
    `${fit.inner != null ? ", inner " + fmtNum(fit.inner, 3) : ""}${fit.logo != null ? ", logo " + fmtNum(fit.logo, 3) : ""}` +
    `${fr.flags && fr.flags.length ? " · " + fr.flags.join(", ") : ""}`;
}
