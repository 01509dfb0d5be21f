/* ordertrack page: talks to the REST API of the same server (no framework, no build step).
 *
 * Flow: choose a video -> POST /v1/videos/preview (first frame + automatic ROI) -> click the screw
 * -> POST /v1/videos (byte progress) -> SSE /v1/jobs/{id}/events -> GET result -> plots drawn here
 * on <canvas>. Order spectra: POST /v1/order-spectra (multipart). Errors are the server's
 * problem+json title and detail. The API key (when the server wants one) is asked once and kept
 * in sessionStorage.
 *
 * Modules: page.js (shared state, DOM helpers), api.js, plots.js, video.js (1-2), orders.js (3);
 * this one checks the server, lists the jobs and wires the page.
 */
import { $, $$, download, downloadFrom, fmtBytes, fmtNum, fmtSpeed, fmtTime, showProblem, speedVal, state, unitLabel } from "./page.js";
import { api, ApiProblem, askKey, getJSON } from "./api.js";
import { hoverReadout } from "./plots.js";
import { drawPreview, frameAtTime, iasCsv, nextFlagged, nudgeRoi, refreshStart, renderIas, setFile, setRoiFromClick, showFrame, showIas, startTracking, useAutoRoi } from "./video.js";
import { ordersCsv, renderOrders, showOrders, startOrders } from "./orders.js";

// ---------------------------------------------------------------- server status & jobs list
export async function checkServer() {
  const pill = $("#server-status");
  try {
    const r = await fetch("/readyz");
    pill.textContent = r.ok ? "server ready" : "server not ready";
    pill.className = "pill " + (r.ok ? "ok" : "bad");
  } catch (e) {
    pill.textContent = "server unreachable";
    pill.className = "pill bad";
  }
}

export let jobsTimer = null;
export async function refreshJobs() {
  clearTimeout(jobsTimer);
  const section = $("#jobs-section");
  try {
    if (state.keyDeclined) throw new ApiProblem({ title: "API key needed", detail: "use the API key button to enter it" });
    const body = await getJSON("/v1/jobs?limit=100");
    state.jobs = body.jobs;
    renderJobs();
    fillSpeedJobs();
    showProblem(section, null);
  } catch (e) {
    showProblem(section, e);
  }
  const active = state.jobs.some((j) => j.status === "queued" || j.status === "running");
  if (!document.hidden) jobsTimer = setTimeout(refreshJobs, active ? 2000 : 10000);
}

export function renderJobs() {
  const tbody = $("#jobs-table tbody");
  const rows = state.jobs.map((job) => {
    const tr = document.createElement("tr");
    tr.dataset.jobId = job.id;
    if ((state.ias && state.ias.job.id === job.id) || (state.orders && state.orders.job.id === job.id)) tr.className = "current";
    const td = (text, cls) => { const c = document.createElement("td"); if (cls) c.className = cls; c.textContent = text; return c; };
    const created = td(fmtTime(job.created_at));
    created.title = job.created_at;
    const kind = td(job.kind === "video" ? "video" : "orders");
    const input = td(job.input && job.input.filename ? job.input.filename : "–");
    input.title = `${job.id}${job.input && job.input.bytes != null ? " · " + fmtBytes(job.input.bytes) : ""}`;
    const st = document.createElement("td");
    const badge = document.createElement("span");
    badge.className = "badge " + job.status;
    badge.textContent = job.status;
    st.append(badge);
    if (job.error) st.title = `${job.error.title}: ${job.error.detail}`;
    const q = job.quality;
    if (q && (q.verdict === "degraded" || q.verdict === "unusable")) {  // succeeded, but the speed is not (all) trustworthy
      const vb = document.createElement("span");
      vb.className = "badge " + q.verdict;
      vb.textContent = q.verdict;
      vb.title = (q.reasons || []).join("; ");
      st.append(vb);
    }
    const pr = document.createElement("td");
    if (job.status === "queued" || job.status === "running") {
      const bar = document.createElement("progress");
      bar.max = Math.max(1, job.progress.total);
      bar.value = job.progress.done;
      bar.setAttribute("aria-label", `progress of ${job.input.filename || job.id}`);
      pr.append(bar);
    } else {
      pr.textContent = `${job.progress.done} / ${job.progress.total}`;
    }
    const act = document.createElement("td");
    act.className = "actions";
    const btn = (label, cls, fn, aria) => {
      const b = document.createElement("button");
      b.type = "button"; b.className = `small ${cls}`; b.textContent = label;
      b.setAttribute("aria-label", `${aria} ${job.kind} job ${job.input.filename || job.id}`);
      b.addEventListener("click", fn);
      act.append(b);
      return b;
    };
    if (job.status === "succeeded") btn("Open", "secondary", () => openJob(job), "Open");
    if (job.status === "failed" && job.error) btn("Why?", "secondary", () => showProblem($("#jobs-section"), job.error), "Show the error of");
    if (job.status === "queued" || job.status === "running") {
      btn("Cancel", "danger", () => cancelJob(job), "Cancel");
    } else {
      const del = btn("Delete", "danger", () => {
        if (del.dataset.armed) { deleteJob(job); return; }
        del.dataset.armed = "1";
        del.textContent = "Confirm delete";
        setTimeout(() => { if (del.isConnected) { delete del.dataset.armed; del.textContent = "Delete"; } }, 5000);
      }, "Delete");
    }
    tr.append(created, kind, input, st, pr, act);
    return tr;
  });
  // a keyboard user keeps their place: the rows are rebuilt, the focus goes back to the same job
  // (the same button if it is still there: Cancel becomes Delete), else to the refresh button
  const focused = document.activeElement;
  const kept = focused && focused.closest ? focused.closest("#jobs-table tr[data-job-id]") : null;
  tbody.replaceChildren(...rows);
  $("#jobs-empty").hidden = rows.length > 0;
  if (kept) {
    const row = rows.find((r) => r.dataset.jobId === kept.dataset.jobId);
    const buttons = row ? [...row.querySelectorAll("button")] : [];
    (buttons.find((b) => b.textContent === focused.textContent) || buttons[0] || $("#jobs-refresh")).focus();
  }
}

export async function cancelJob(job) {
  try {
    await api(`/v1/jobs/${job.id}`, { method: "DELETE" });
  } catch (e) {
    showProblem($("#jobs-section"), e);
  }
  refreshJobs();
}

export async function deleteJob(job) {
  try {
    await api(`/v1/jobs/${job.id}`, { method: "DELETE" });
    if (state.ias && state.ias.job.id === job.id) { state.ias = null; $("#speed-section").hidden = true; }
    if (state.orders && state.orders.job.id === job.id) { state.orders = null; $("#orders-result").hidden = true; $("#orders-placeholder").hidden = false; }
  } catch (e) {
    showProblem($("#jobs-section"), e);
  }
  refreshJobs();
}

export async function openJob(job) {
  try {
    const result = await getJSON(`/v1/jobs/${job.id}/result`);
    if (job.kind === "video") {
      showIas(job, result);
      $("#speed-section").scrollIntoView({ behavior: "smooth", block: "start" });
    } else {
      showOrders(job, result);
      $("#orders-section").scrollIntoView({ behavior: "smooth", block: "start" });
    }
    renderJobs();
  } catch (e) {
    showProblem($("#jobs-section"), e);
  }
}

export function fillSpeedJobs() {
  const sel = $("#speed-job-select");
  const keep = sel.value;
  const videos = state.jobs.filter((j) => j.kind === "video" && j.status === "succeeded");
  const opts = videos.map((j) => {
    const o = document.createElement("option");
    o.value = j.id;
    o.textContent = `${j.input.filename || "video"} · ${fmtTime(j.finished_at || j.created_at)} · ${j.id.slice(0, 8)}`;
    return o;
  });
  if (!opts.length) {
    const o = document.createElement("option");
    o.value = ""; o.textContent = "— no finished video job yet —";
    opts.push(o);
  }
  sel.replaceChildren(...opts);
  const want = state.preferSpeedJob || keep;
  if (want && videos.some((j) => j.id === want)) sel.value = want;
}


// ---------------------------------------------------------------- wiring
function init() {
  const vs = $("#video-section");
  $("#video-file").addEventListener("change", (e) => setFile(e.target.files[0] || null));
  const drop = $("#drop-zone");
  ["dragenter", "dragover"].forEach((t) => drop.addEventListener(t, (e) => { e.preventDefault(); drop.classList.add("over"); }));
  ["dragleave", "drop"].forEach((t) => drop.addEventListener(t, () => drop.classList.remove("over")));
  drop.addEventListener("drop", (e) => {
    e.preventDefault();
    const f = e.dataTransfer.files[0];
    if (f) setFile(f);
  });
  $("#preview-canvas").addEventListener("click", setRoiFromClick);
  $("#preview-canvas").addEventListener("keydown", nudgeRoi);
  ["#roi-x", "#roi-y", "#roi-size"].forEach((s) => $(s).addEventListener("input", () => {
    state.roiSource = "typed"; $("#roi-source").textContent = "ROI as typed."; refreshStart(); drawPreview();
  }));
  $("#roi-auto").addEventListener("click", useAutoRoi);
  $("#track-form").addEventListener("submit", startTracking);
  $("#track-cancel").addEventListener("click", async (e) => {
    const id = e.target.dataset.jobId;
    if (!id) return;
    try { await api(`/v1/jobs/${id}`, { method: "DELETE" }); } catch (err) { showProblem(vs, err); }
  });

  $$("input[name=unit]").forEach((r) => r.addEventListener("change", () => {
    state.unit = $("input[name=unit]:checked").value;
    renderIas();
    if (state.orders) renderOrders();
  }));
  hoverReadout($("#ias-canvas"), $("#ias-readout"), (i) => {
    const ias = state.ias.result.ias;
    const v = (a) => fmtSpeed(speedVal(a[i]));
    return `t = ${ias.t_s[i].toFixed(3)} s · recommended ${ias.valid[i] ? v(ias.rev_per_s) : "– (not confirmed)"} · ` +
      `differencing ${v(ias.methods.differencing.rev_per_s)} · Hilbert ${v(ias.methods.hilbert.rev_per_s)} ${unitLabel()}`;
  });
  hoverReadout($("#spectrum-canvas"), $("#spectrum-readout"), (i) => {
    const r = state.orders.result;
    return `order ${r.orders[i].toFixed(3)} · amplitude ${fmtNum(r.amplitude[i], 4)} (${r.amplitude_kind})`;
  });
  const ss = $("#speed-section");
  $("#dl-ias-json").addEventListener("click", () => {
    const { job, result } = state.ias;
    download(`ordertrack-${job.id.slice(0, 8)}-result.json`, new Blob([JSON.stringify(result, null, 1)], { type: "application/json" }));
  });
  $("#dl-ias-csv").addEventListener("click", () => {
    const { job, result } = state.ias;
    download(`ordertrack-${job.id.slice(0, 8)}-speed.csv`, new Blob([iasCsv(result)], { type: "text/csv" }));
  });
  $("#dl-ias-png").addEventListener("click", () => downloadFrom(ss, `/v1/jobs/${state.ias.job.id}/plot.png`, `ordertrack-${state.ias.job.id.slice(0, 8)}-ias.png`));
  $("#dl-overlay").addEventListener("click", () => downloadFrom(ss, `/v1/jobs/${state.ias.job.id}/overlay.mp4`, `ordertrack-${state.ias.job.id.slice(0, 8)}-overlay.mp4`));
  const slider = $("#frame-slider");
  let frameTimer = null;
  slider.addEventListener("input", () => { clearTimeout(frameTimer); frameTimer = setTimeout(() => showFrame(+slider.value), 60); });
  $("#frame-prev").addEventListener("click", () => showFrame(state.frameIndex - 1));
  $("#frame-next").addEventListener("click", () => showFrame(state.frameIndex + 1));
  $("#frame-flagged").addEventListener("click", () => {
    const i = nextFlagged(state.ias.result, state.frameIndex);
    if (i >= 0) showFrame(i);
  });
  // the speed plot's legend switches its methods' curves; a click on the plot shows that frame
  $("#ias-legend").addEventListener("change", (ev) => {
    const key = ev.target.dataset.series;
    if (!key) return;
    if (ev.target.checked) state.hiddenSeries.delete(key); else state.hiddenSeries.add(key);
    renderIas();
  });
  $("#ias-canvas").addEventListener("click", (ev) => {
    const p = $("#ias-canvas")._plot;
    if (!p || !state.ias) return;
    const rect = ev.currentTarget.getBoundingClientRect();
    const x = ev.clientX - rect.left;
    if (x < p.m.l || x > p.m.l + p.pw) return;
    showFrame(frameAtTime(state.ias.result, p.x0 + ((x - p.m.l) / p.pw) * (p.x1 - p.x0)));
  });

  const os = $("#orders-section");
  $("#orders-form").addEventListener("submit", startOrders);
  $$("input[name=speed-src]").forEach((r) => r.addEventListener("change", () => {
    const v = $("input[name=speed-src]:checked").value;
    $$("[data-src]", os).forEach((el) => { el.hidden = el.dataset.src !== v; });
  }));
  $("#dl-ord-json").addEventListener("click", () => {
    const { job, result } = state.orders;
    download(`ordertrack-${job.id.slice(0, 8)}-orders.json`, new Blob([JSON.stringify(result, null, 1)], { type: "application/json" }));
  });
  $("#dl-ord-csv").addEventListener("click", () => {
    const { job, result } = state.orders;
    download(`ordertrack-${job.id.slice(0, 8)}-spectrum.csv`, new Blob([ordersCsv(result)], { type: "text/csv" }));
  });
  $("#dl-ord-png").addEventListener("click", () => downloadFrom(os, `/v1/jobs/${state.orders.job.id}/plot.png`, `ordertrack-${state.orders.job.id.slice(0, 8)}-orders.png`));

  $("#jobs-refresh").addEventListener("click", () => { state.keyDeclined = false; refreshJobs(); });
  $("#key-button").addEventListener("click", async () => {
    state.keyDeclined = false;
    if (await askKey("Enter the server's API key (kept for this browser tab only).")) refreshJobs();
  });
  document.addEventListener("visibilitychange", () => { if (!document.hidden) refreshJobs(); });
  let resizeTimer = null;
  window.addEventListener("resize", () => {
    clearTimeout(resizeTimer);
    resizeTimer = setTimeout(() => { drawPreview(); renderIas(); renderOrders(); }, 150);
  });
  checkServer();
  refreshJobs();
}

if (document.readyState === "loading") document.addEventListener("DOMContentLoaded", init);
else init();
