/* ordertrack page: talks to the REST API of the same server (no framework, no build step).
 *
 * Flow: choose a video -> POST /v1/videos/preview (first frame + automatic ROI) -> click the screw
 * -> POST /v1/videos (byte progress) -> SSE /v1/jobs/{id}/events -> GET result -> plots drawn here
 * on <canvas>. Order spectra: POST /v1/order-spectra (multipart). Errors are the server's
 * problem+json title and detail. The API key (when the server wants one) is asked once and kept
 * in sessionStorage.
 */
"use strict";

(() => {
  const KEY_STORE = "ordertrack.apiKey";
  const PREVIEW_HEAD_BYTES = 64 * 1024 * 1024; // large files: try the first 64 MiB for the preview
  const $ = (sel, root = document) => root.querySelector(sel);
  const $$ = (sel, root = document) => Array.from(root.querySelectorAll(sel));

  const state = {
    key: sessionStorage.getItem(KEY_STORE) || null,
    keyPrompt: null, // pending Promise of the key dialog (one at a time)
    keyDeclined: false,
    file: null,
    preview: null, // VideoPreview from the server
    previewImg: null,
    roiSource: "",
    trackJob: null, // the video job being tracked / shown
    trackAbort: null,
    ias: null, // {job, result}
    orders: null, // {job, result}
    unit: "rpm",
    overlayJobs: new Set(),
    jobs: [],
    frameIndex: 0,
    frameToken: 0,
  };
  window.ordertrack = state; // for debugging and the browser tests

  // ---------------------------------------------------------------- API helpers
  class ApiProblem extends Error {
    constructor(p) {
      super(p.detail || p.title || "error");
      this.title = p.title || "Error";
      this.detail = p.detail || "";
      this.status = p.status || 0;
      this.type = p.type || "";
      this.errors = Array.isArray(p.errors) ? p.errors : null;
    }
  }

  async function problemFrom(status, contentType, text) {
    if (contentType && contentType.includes("json")) {
      try {
        const body = JSON.parse(text);
        if (body && (body.title || body.detail)) return new ApiProblem({ status, ...body });
      } catch (e) { /* fall through */ }
    }
    const title = status ? `HTTP ${status}` : "Network error";
    return new ApiProblem({ status, title, detail: (text || "").slice(0, 300) || "the server did not answer" });
  }

  function authHeaders() {
    return state.key ? { Authorization: "Bearer " + state.key } : {};
  }

  /** Ask for the API key (once; concurrent callers share the dialog). Resolves true when a key was given. */
  function askKey(reason) {
    if (state.keyPrompt) return state.keyPrompt;
    const dlg = $("#key-dialog");
    $("#key-why").textContent = reason ||
      "This server needs an API key. It is kept for this browser tab only.";
    $("#key-input").value = "";
    state.keyPrompt = new Promise((resolve) => {
      const done = () => {
        dlg.removeEventListener("close", done);
        const key = $("#key-input").value.trim();
        state.keyPrompt = null;
        if (dlg.returnValue === "ok" && key) {
          state.key = key;
          state.keyDeclined = false;
          sessionStorage.setItem(KEY_STORE, key);
          resolve(true);
        } else {
          state.keyDeclined = true;
          resolve(false);
        }
      };
      dlg.addEventListener("close", done);
      dlg.returnValue = "";
      dlg.showModal();
      $("#key-input").focus();
    });
    return state.keyPrompt;
  }

  async function on401(problem) {
    if (state.keyDeclined && !state.keyPrompt) return false;
    if (state.key) {
      state.key = null;
      sessionStorage.removeItem(KEY_STORE);
    }
    return askKey(`${problem.title}: ${problem.detail}. Enter the server's API key (kept for this tab only).`);
  }

  /** fetch() with the key; a problem+json error is thrown as ApiProblem; 401 asks for the key and retries. */
  async function api(path, opts = {}) {
    for (let attempt = 0; ; attempt++) {
      let r;
      try {
        r = await fetch(path, { ...opts, headers: { ...authHeaders(), ...(opts.headers || {}) } });
      } catch (e) {
        if (e.name === "AbortError") throw e;
        throw new ApiProblem({ title: "Network error", detail: `the server cannot be reached (${e.message})` });
      }
      if (r.ok) return r;
      const p = await problemFrom(r.status, r.headers.get("content-type"), await r.text());
      if (r.status === 401 && attempt < 3 && (await on401(p))) continue;
      throw p;
    }
  }

  const getJSON = async (path, opts) => (await api(path, opts)).json();

  /** XHR upload with byte progress (fetch has none). Resolves the parsed JSON of a 2xx answer. */
  function xhrSend(method, url, body, headers, onProgress) {
    const once = () => new Promise((resolve, reject) => {
      const xhr = new XMLHttpRequest();
      xhr.open(method, url);
      for (const [k, v] of Object.entries({ ...authHeaders(), ...headers })) xhr.setRequestHeader(k, v);
      xhr.upload.onprogress = (ev) => onProgress && onProgress(ev.loaded, ev.lengthComputable ? ev.total : 0);
      xhr.onload = async () => {
        if (xhr.status >= 200 && xhr.status < 300) {
          try { resolve(JSON.parse(xhr.responseText)); } catch (e) { resolve(null); }
        } else {
          reject(await problemFrom(xhr.status, xhr.getResponseHeader("content-type"), xhr.responseText));
        }
      };
      xhr.onerror = () => reject(new ApiProblem({ title: "Network error", detail: "the upload did not reach the server" }));
      xhr.onabort = () => reject(new ApiProblem({ title: "Upload aborted", detail: "the upload was stopped" }));
      xhr.send(body);
    });
    return (async () => {
      for (let attempt = 0; ; attempt++) {
        try {
          return await once();
        } catch (p) {
          if (p.status === 401 && attempt < 3 && (await on401(p))) continue;
          throw p;
        }
      }
    })();
  }

  /** Follow a job: SSE over fetch (EventSource cannot send the key), polling as the fallback. */
  async function followJob(id, onProgress, signal) {
    try {
      const r = await api(`/v1/jobs/${id}/events`, { headers: { Accept: "text/event-stream" }, signal });
      const reader = r.body.pipeThrough(new TextDecoderStream()).getReader();
      let buf = "";
      for (;;) {
        const { value, done } = await reader.read();
        if (done) break;
        buf += value.replace(/\r\n/g, "\n");
        let cut;
        while ((cut = buf.indexOf("\n\n")) >= 0) {
          const block = buf.slice(0, cut);
          buf = buf.slice(cut + 2);
          let event = "message";
          const data = [];
          for (const line of block.split("\n")) {
            if (line.startsWith("event:")) event = line.slice(6).trim();
            else if (line.startsWith("data:")) data.push(line.slice(5).replace(/^ /, ""));
          }
          if (!data.length) continue;
          let obj;
          try { obj = JSON.parse(data.join("\n")); } catch (e) { continue; }
          if (event === "progress") onProgress(obj);
          else if (event === "status") { reader.cancel().catch(() => {}); return obj; }
        }
      }
    } catch (e) {
      if (e.name === "AbortError") throw e;
      if (e instanceof ApiProblem && e.status === 404) throw e;
    }
    // the stream broke or ended early: poll with the server's Retry-After
    for (;;) {
      if (signal && signal.aborted) throw new DOMException("aborted", "AbortError");
      const r = await api(`/v1/jobs/${id}`, { signal });
      const job = await r.json();
      onProgress({ done: job.progress.done, total: job.progress.total, status: job.status });
      if (["succeeded", "failed", "cancelled"].includes(job.status)) return job;
      const wait = parseFloat(r.headers.get("retry-after") || "1");
      await new Promise((res) => setTimeout(res, Math.min(Math.max(wait, 0.25), 5) * 1000));
    }
  }

  // ---------------------------------------------------------------- problems
  function sectionOf(el) { return el.closest("section"); }

  function showProblem(section, err) {
    const box = $(".problem", section);
    if (!err) { box.hidden = true; box.replaceChildren(); return; }
    const p = err instanceof ApiProblem ? err : new ApiProblem({ title: "Error", detail: String(err && err.message || err) });
    const title = document.createElement("strong");
    title.className = "problem-title";
    title.textContent = p.title;
    const detail = document.createElement("p");
    detail.className = "problem-detail";
    detail.textContent = p.detail;
    const close = document.createElement("button");
    close.type = "button";
    close.className = "problem-close";
    close.setAttribute("aria-label", "Dismiss the error");
    close.textContent = "×";
    close.addEventListener("click", () => showProblem(section, null));
    const kids = [title, detail];
    if (p.errors && p.errors.length) {
      const ul = document.createElement("ul");
      for (const e of p.errors) {
        const li = document.createElement("li");
        li.textContent = `${(e.loc || []).join(".")}: ${e.msg}`;
        ul.append(li);
      }
      kids.push(ul);
    }
    kids.push(close);
    box.replaceChildren(...kids);
    box.dataset.status = p.status || "";
    box.hidden = false;
  }

  // ---------------------------------------------------------------- formatting
  const fmtBytes = (n) => n < 1024 ? `${n} B` : n < 1048576 ? `${(n / 1024).toFixed(1)} KiB`
    : n < 1073741824 ? `${(n / 1048576).toFixed(1)} MiB` : `${(n / 1073741824).toFixed(2)} GiB`;
  const unitLabel = () => (state.unit === "rpm" ? "rpm" : "rev/s");
  const speedVal = (revs) => (revs == null ? null : state.unit === "rpm" ? revs * 60 : revs);
  const fmtSpeed = (v) => (v == null || !isFinite(v) ? "–" : state.unit === "rpm" ? v.toFixed(1) : v.toFixed(3));
  const fmtTime = (iso) => {
    if (!iso) return "";
    const d = new Date(iso);
    return isNaN(d) ? iso : d.toLocaleString([], { month: "short", day: "numeric", hour: "2-digit", minute: "2-digit", second: "2-digit" });
  };
  function fmtNum(v, digits = 4) {
    if (v == null || !isFinite(v)) return "–";
    const a = Math.abs(v);
    if (a !== 0 && (a < 1e-3 || a >= 1e5)) return v.toExponential(digits - 1);
    return Number(v.toPrecision(digits)).toString();
  }

  function download(name, blob) {
    const url = URL.createObjectURL(blob);
    const a = document.createElement("a");
    a.href = url;
    a.download = name;
    document.body.append(a);
    a.click();
    a.remove();
    setTimeout(() => URL.revokeObjectURL(url), 10000);
  }

  async function downloadFrom(section, path, name) {
    try {
      const r = await api(path);
      download(name, await r.blob());
    } catch (e) {
      showProblem(section, e);
    }
  }

  // ---------------------------------------------------------------- plotting (canvas)
  function niceStep(span, n) {
    const raw = (span || 1) / n;
    const mag = Math.pow(10, Math.floor(Math.log10(raw)));
    const f = raw / mag;
    return (f >= 7.5 ? 10 : f >= 3.5 ? 5 : f >= 1.5 ? 2 : 1) * mag;
  }
  function ticks(lo, hi, n) {
    const step = niceStep(hi - lo, n);
    const out = [];
    for (let v = Math.ceil(lo / step) * step; v <= hi + step * 1e-9; v += step) out.push(Math.abs(v) < step * 1e-9 ? 0 : v);
    const dec = Math.max(0, -Math.floor(Math.log10(step) + 1e-9));
    return { values: out, fmt: (v) => v.toFixed(Math.min(dec, 6)) };
  }
  function extent(arrays, pad) {
    let lo = Infinity, hi = -Infinity;
    for (const a of arrays) for (const v of a) if (v != null && isFinite(v)) { if (v < lo) lo = v; if (v > hi) hi = v; }
    if (!isFinite(lo)) return [0, 1];
    if (hi === lo) { const d = Math.abs(lo) * 0.1 || 1; return [lo - d, hi + d]; }
    const d = (hi - lo) * pad;
    return [lo - d, hi + d];
  }

  function setupCanvas(canvas) {
    const dpr = window.devicePixelRatio || 1;
    const w = canvas.clientWidth || 600, h = canvas.clientHeight || 300;
    canvas.width = Math.round(w * dpr);
    canvas.height = Math.round(h * dpr);
    const ctx = canvas.getContext("2d");
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    return { ctx, w, h };
  }

  /** A line plot: series [{x, y, color, width, label, alpha}] (null y breaks a line). */
  function linePlot(canvas, { series, xLabel, yLabel, xRange, yRange, marks }) {
    const { ctx, w, h } = setupCanvas(canvas);
    const m = { l: 66, r: 18, t: 14, b: 46 };
    const pw = w - m.l - m.r, ph = h - m.t - m.b;
    const [x0, x1] = xRange || extent(series.map((s) => s.x), 0);
    const [y0, y1] = yRange || extent(series.map((s) => s.y), 0.06);
    const X = (v) => m.l + ((v - x0) / (x1 - x0 || 1)) * pw;
    const Y = (v) => m.t + ph - ((v - y0) / (y1 - y0 || 1)) * ph;
    ctx.fillStyle = "#fff";
    ctx.fillRect(0, 0, w, h);
    ctx.font = "12px system-ui, sans-serif";
    ctx.lineWidth = 1;
    const tx = ticks(x0, x1, Math.max(3, Math.round(pw / 90)));
    const ty = ticks(y0, y1, Math.max(3, Math.round(ph / 45)));
    ctx.strokeStyle = "#e6e9ef";
    ctx.fillStyle = "#4a5565";
    ctx.textAlign = "center";
    ctx.textBaseline = "top";
    for (const v of tx.values) {
      const px = Math.round(X(v)) + 0.5;
      ctx.beginPath(); ctx.moveTo(px, m.t); ctx.lineTo(px, m.t + ph); ctx.stroke();
      ctx.fillText(tx.fmt(v), px, m.t + ph + 6);
    }
    ctx.textAlign = "right";
    ctx.textBaseline = "middle";
    for (const v of ty.values) {
      const py = Math.round(Y(v)) + 0.5;
      ctx.beginPath(); ctx.moveTo(m.l, py); ctx.lineTo(m.l + pw, py); ctx.stroke();
      ctx.fillText(ty.fmt(v), m.l - 6, py);
    }
    ctx.strokeStyle = "#8a94a3";
    ctx.strokeRect(m.l + 0.5, m.t + 0.5, pw, ph);
    ctx.fillStyle = "#1b2430";
    ctx.textAlign = "center";
    ctx.textBaseline = "bottom";
    ctx.fillText(xLabel, m.l + pw / 2, h - 4);
    ctx.save();
    ctx.translate(14, m.t + ph / 2);
    ctx.rotate(-Math.PI / 2);
    ctx.textBaseline = "middle";
    ctx.fillText(yLabel, 0, 0);
    ctx.restore();

    ctx.save();
    ctx.beginPath();
    ctx.rect(m.l, m.t, pw, ph);
    ctx.clip();
    for (const s of series) {
      ctx.strokeStyle = s.color;
      ctx.globalAlpha = s.alpha == null ? 1 : s.alpha;
      ctx.lineWidth = s.width || 1.5;
      ctx.lineJoin = "round";
      ctx.beginPath();
      let pen = false;
      for (let i = 0; i < s.x.length; i++) {
        const v = s.y[i];
        if (v == null || !isFinite(v)) { pen = false; continue; }
        const px = X(s.x[i]), py = Y(v);
        if (pen) ctx.lineTo(px, py); else { ctx.moveTo(px, py); pen = true; }
      }
      ctx.stroke();
    }
    ctx.globalAlpha = 1;
    for (const mk of marks || []) {
      const px = X(mk.x), py = Y(mk.y);
      ctx.fillStyle = mk.color || "#b3261e";
      ctx.beginPath(); ctx.arc(px, py, 3.5, 0, 2 * Math.PI); ctx.fill();
      ctx.fillStyle = "#1b2430";
      ctx.textAlign = "left";
      ctx.textBaseline = "bottom";
      ctx.fillText(mk.label, Math.min(px + 5, m.l + pw - 40), Math.max(py - 3, m.t + 14));
    }
    ctx.restore();
    canvas._plot = { m, pw, ph, x0, x1, y0, y1, series };
  }

  /** Index of the x nearest to v in a sorted array. */
  function nearest(xs, v) {
    let lo = 0, hi = xs.length - 1;
    while (hi - lo > 1) { const mid = (lo + hi) >> 1; if (xs[mid] < v) lo = mid; else hi = mid; }
    return Math.abs(xs[lo] - v) <= Math.abs(xs[hi] - v) ? lo : hi;
  }

  function hoverReadout(canvas, out, describe) {
    canvas.addEventListener("mousemove", (ev) => {
      const p = canvas._plot;
      if (!p) return;
      const rect = canvas.getBoundingClientRect();
      const x = ev.clientX - rect.left;
      if (x < p.m.l || x > p.m.l + p.pw) { out.textContent = ""; return; }
      const v = p.x0 + ((x - p.m.l) / p.pw) * (p.x1 - p.x0);
      out.textContent = describe(nearest(p.series[0].x, v));
    });
    canvas.addEventListener("mouseleave", () => { out.textContent = ""; });
  }

  // viridis-like colour map, t in [0, 1]
  const CMAP = [[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]];
  function cmap(t) {
    t = Math.min(1, Math.max(0, t)) * (CMAP.length - 1);
    const i = Math.min(CMAP.length - 2, Math.floor(t)), f = t - i;
    return CMAP[i].map((c, k) => Math.round(c + (CMAP[i + 1][k] - c) * f));
  }

  function heatmap(canvas, map) {
    const { ctx, w, h } = setupCanvas(canvas);
    const m = { l: 66, r: 74, t: 14, b: 46 };
    const pw = w - m.l - m.r, ph = h - m.t - m.b;
    const rows = map.orders.length, cols = map.rev_per_s.length;
    ctx.fillStyle = "#fff";
    ctx.fillRect(0, 0, w, h);
    let mx = 0;
    for (const r of map.amplitude) for (const v of r) if (isFinite(v) && v > mx) mx = v;
    const DB = 60;
    const img = ctx.createImageData(cols, rows);
    for (let i = 0; i < rows; i++) {
      for (let j = 0; j < cols; j++) {
        const v = map.amplitude[i][j];
        const db = v > 0 && mx > 0 ? 20 * Math.log10(v / mx) : -DB;
        const [r, g, b] = cmap((db + DB) / DB);
        const k = ((rows - 1 - i) * cols + j) * 4; // order increases upwards
        img.data[k] = r; img.data[k + 1] = g; img.data[k + 2] = b; img.data[k + 3] = 255;
      }
    }
    const off = document.createElement("canvas");
    off.width = cols; off.height = rows;
    off.getContext("2d").putImageData(img, 0, 0);
    ctx.imageSmoothingEnabled = false;
    ctx.drawImage(off, m.l, m.t, pw, ph);
    // axes (cell centres)
    const sp = map.rev_per_s.map((v) => speedVal(v));
    const dx = cols > 1 ? (sp[cols - 1] - sp[0]) / (cols - 1) : 1;
    const dy = rows > 1 ? (map.orders[rows - 1] - map.orders[0]) / (rows - 1) : 1;
    const [x0, x1] = [sp[0] - dx / 2, sp[cols - 1] + dx / 2];
    const [y0, y1] = [map.orders[0] - dy / 2, map.orders[rows - 1] + dy / 2];
    const X = (v) => m.l + ((v - x0) / (x1 - x0 || 1)) * pw;
    const Y = (v) => m.t + ph - ((v - y0) / (y1 - y0 || 1)) * ph;
    ctx.font = "12px system-ui, sans-serif";
    ctx.fillStyle = "#4a5565";
    ctx.strokeStyle = "#4a5565";
    ctx.textAlign = "center"; ctx.textBaseline = "top";
    for (const v of ticks(x0, x1, Math.max(3, Math.round(pw / 90))).values) {
      ctx.fillText(fmtNum(v, 4), X(v), m.t + ph + 6);
      ctx.beginPath(); ctx.moveTo(X(v), m.t + ph); ctx.lineTo(X(v), m.t + ph + 4); ctx.stroke();
    }
    ctx.textAlign = "right"; ctx.textBaseline = "middle";
    const ty = ticks(y0, y1, Math.max(3, Math.round(ph / 45)));
    for (const v of ty.values) {
      ctx.fillText(ty.fmt(v), m.l - 6, Y(v));
      ctx.beginPath(); ctx.moveTo(m.l - 4, Y(v)); ctx.lineTo(m.l, Y(v)); ctx.stroke();
    }
    ctx.strokeStyle = "#8a94a3";
    ctx.strokeRect(m.l + 0.5, m.t + 0.5, pw, ph);
    ctx.fillStyle = "#1b2430";
    ctx.textAlign = "center"; ctx.textBaseline = "bottom";
    ctx.fillText(`speed (${unitLabel()})`, m.l + pw / 2, h - 4);
    ctx.save(); ctx.translate(14, m.t + ph / 2); ctx.rotate(-Math.PI / 2); ctx.textBaseline = "middle";
    ctx.fillText("order", 0, 0); ctx.restore();
    // colour bar
    const bx = m.l + pw + 14, bw = 14;
    for (let y = 0; y < ph; y++) {
      const [r, g, b] = cmap(1 - y / ph);
      ctx.fillStyle = `rgb(${r},${g},${b})`;
      ctx.fillRect(bx, m.t + y, bw, 1);
    }
    ctx.fillStyle = "#4a5565";
    ctx.textAlign = "left"; ctx.textBaseline = "middle";
    for (const db of [0, -20, -40, -60]) ctx.fillText(`${db} dB`, bx + bw + 4, m.t + ((-db) / DB) * ph);
  }

  // ---------------------------------------------------------------- server status & jobs list
  async function checkServer() {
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

  let jobsTimer = null;
  async function refreshJobs() {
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

  function renderJobs() {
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
    tbody.replaceChildren(...rows);
    $("#jobs-empty").hidden = rows.length > 0;
  }

  async function cancelJob(job) {
    try {
      await api(`/v1/jobs/${job.id}`, { method: "DELETE" });
    } catch (e) {
      showProblem($("#jobs-section"), e);
    }
    refreshJobs();
  }

  async function deleteJob(job) {
    try {
      await api(`/v1/jobs/${job.id}`, { method: "DELETE" });
      if (state.ias && state.ias.job.id === job.id) { state.ias = null; $("#speed-section").hidden = true; }
      if (state.orders && state.orders.job.id === job.id) { state.orders = null; $("#orders-result").hidden = true; $("#orders-placeholder").hidden = false; }
    } catch (e) {
      showProblem($("#jobs-section"), e);
    }
    refreshJobs();
  }

  async function openJob(job) {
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

  function fillSpeedJobs() {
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

  // ---------------------------------------------------------------- 1. video: preview and ROI
  function setFile(file) {
    const section = $("#video-section");
    showProblem(section, null);
    state.file = file;
    state.preview = null;
    $("#track-start").disabled = true;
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

  function resetBar(bar, text) { $(bar).value = 0; $(bar).max = 1; $(text).textContent = ""; }

  async function loadPreview(file) {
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
    $("#track-start").disabled = false;
    drawPreview();
  }

  function useAutoRoi() {
    const p = state.preview;
    if (!p || !p.auto_roi) return;
    $("#roi-x").value = p.auto_roi.center_x.toFixed(1);
    $("#roi-y").value = p.auto_roi.center_y.toFixed(1);
    $("#roi-size").value = p.auto_roi.size;
    state.roiSource = "auto";
    $("#roi-source").textContent = "Automatic ROI (rotation centre found in the first seconds). Click to change it.";
    drawPreview();
  }

  function currentRoi() {
    const x = parseFloat($("#roi-x").value), y = parseFloat($("#roi-y").value), s = parseInt($("#roi-size").value, 10);
    return { x: isFinite(x) ? x : null, y: isFinite(y) ? y : null, size: isFinite(s) ? s : null };
  }

  function drawPreview() {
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

  function setRoiFromClick(ev) {
    const p = state.preview, canvas = $("#preview-canvas");
    if (!p) return;
    const rect = canvas.getBoundingClientRect();
    const x = ((ev.clientX - rect.left) / rect.width) * p.width - 0.5;
    const y = ((ev.clientY - rect.top) / rect.height) * p.height - 0.5;
    $("#roi-x").value = Math.min(Math.max(x, 0), p.width - 1).toFixed(1);
    $("#roi-y").value = Math.min(Math.max(y, 0), p.height - 1).toFixed(1);
    state.roiSource = "click";
    $("#roi-source").textContent = "ROI centred where you clicked.";
    drawPreview();
  }

  function nudgeRoi(ev) {
    const d = { ArrowLeft: [-1, 0], ArrowRight: [1, 0], ArrowUp: [0, -1], ArrowDown: [0, 1] }[ev.key];
    if (!d || !state.preview) return;
    ev.preventDefault();
    const step = ev.shiftKey ? 10 : 1, roi = currentRoi();
    const x = (roi.x ?? state.preview.width / 2) + d[0] * step, y = (roi.y ?? state.preview.height / 2) + d[1] * step;
    $("#roi-x").value = x.toFixed(1);
    $("#roi-y").value = y.toFixed(1);
    state.roiSource = "keys";
    $("#roi-source").textContent = `ROI centre ${x.toFixed(1)}, ${y.toFixed(1)}.`;
    drawPreview();
  }

  // ---------------------------------------------------------------- 1. video: upload and track
  async function startTracking(ev) {
    ev.preventDefault();
    const section = $("#video-section");
    const file = state.file;
    if (!file) return;
    showProblem(section, null);
    const q = new URLSearchParams();
    const roi = currentRoi();
    if (roi.x != null && roi.y != null) { q.set("center_x", roi.x); q.set("center_y", roi.y); }
    if (roi.size) q.set("size", roi.size);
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
      start.disabled = !state.preview;
    }
  }

  async function trackJob(job) {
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
  const COLORS = { rec: "#1f4e9c", diff: "#e07b00", hilb: "#2a9d4b" };

  function iasStats(ias) {
    const vals = [];
    ias.rev_per_s.forEach((v, i) => { if (v != null && isFinite(v) && ias.valid[i]) vals.push(v); });
    const mean = vals.length ? vals.reduce((a, b) => a + b, 0) / vals.length : null;
    return {
      mean, min: vals.length ? Math.min(...vals) : null, max: vals.length ? Math.max(...vals) : null,
      nValid: vals.length,
    };
  }

  function showIas(job, result) {
    state.ias = { job, result };
    state.frameIndex = 0;
    const section = $("#speed-section");
    section.hidden = false;
    showProblem(section, null);
    $("#speed-job").textContent = `job ${job.id}`;
    section.dataset.jobId = job.id;
    $("#dl-overlay").hidden = !state.overlayJobs.has(job.id);
    const n = result.frames.length;
    const slider = $("#frame-slider");
    slider.max = Math.max(0, n - 1);
    slider.value = 0;
    renderIas();
    showFrame(0);
    fillSpeedJobs();
  }

  function renderIas() {
    if (!state.ias) return;
    const { result } = state.ias;
    const ias = result.ias, meta = result.meta;
    const masked = (a, valid) => a.map((v, i) => (valid && valid[i] === false ? null : speedVal(v)));
    const rec = ias.recommended || "differencing";
    const dif = ias.methods.differencing, hil = ias.methods.hilbert;
    const recommended = { x: ias.t_s, y: masked(ias.rev_per_s, ias.valid), color: COLORS.rec, width: 2.5, label: `recommended: ${rec}` };
    const series = [
      recommended,
      { x: ias.t_s, y: masked(dif.rev_per_s, dif.valid), color: COLORS.diff, width: 1, alpha: 0.85, label: "differencing" },
      { x: ias.t_s, y: masked(hil.rev_per_s, hil.valid), color: COLORS.hilb, width: 1, alpha: 0.85, label: "Hilbert" },
    ];
    // the y range follows the recommended estimate (a method's outliers are clipped, not zoomed out to)
    const nRec = recommended.y.filter((v) => v != null && isFinite(v)).length;
    const yRange = nRec >= 2 ? extent([recommended.y], 0.12) : undefined;
    const canvas = $("#ias-canvas");
    linePlot(canvas, { series: [series[1], series[2], series[0]], xLabel: "time (s)", yLabel: `speed (${unitLabel()})`, yRange });
    canvas._plot.series = series;
    canvas.setAttribute("aria-label", `Shaft speed in ${unitLabel()} versus time over ${meta.n_frames} frames: ` +
      `recommended estimate (${rec}), differencing and Hilbert methods`);
    $("#ias-legend").replaceChildren(...series.map((s) => {
      const li = document.createElement("li");
      const sw = document.createElement("span");
      sw.className = "sw"; sw.style.background = s.color; sw.style.height = s.width > 2 ? "0.35rem" : "0.2rem";
      li.append(sw, document.createTextNode(s.label));
      return li;
    }));
    const st = iasStats(ias);
    const u = unitLabel();
    const rows = [
      ["mean", `Mean speed (${u})`, fmtSpeed(speedVal(st.mean))],
      ["min", `Minimum (${u})`, fmtSpeed(speedVal(st.min))],
      ["max", `Maximum (${u})`, fmtSpeed(speedVal(st.max))],
      ["valid", "Valid samples", `${st.nValid} / ${ias.t_s.length}`],
      ["frames", "Frames", `${meta.n_frames}`],
      ["fps", "Frame rate (fps)", meta.fps_nominal.toFixed(2)],
      ["video", "Video", `${meta.width}×${meta.height}`],
      ["roi", "ROI centre, size (px)", `${meta.roi.center_x.toFixed(1)}, ${meta.roi.center_y.toFixed(1)}, ${meta.roi.size}`],
      ["flagged", "Flagged frames", `${meta.n_flagged}`],
      ["method", "Recommended method", rec],
      ["elapsed", "Tracking time (s)", meta.elapsed_s.toFixed(1)],
    ];
    $("#ias-summary").replaceChildren(...rows.flatMap(([key, label, value]) => {
      const dt = document.createElement("dt"); dt.textContent = label;
      const dd = document.createElement("dd"); dd.textContent = value; dd.dataset.stat = key;
      return [dt, dd];
    }));
  }

  function iasCsv(result) {
    const ias = result.ias;
    const f = (v) => (v == null ? "" : String(v));
    const lines = ["t_s,rev_per_s,rpm,valid,differencing_rev_per_s,hilbert_rev_per_s"];
    for (let i = 0; i < ias.t_s.length; i++) {
      lines.push([ias.t_s[i], f(ias.rev_per_s[i]), f(ias.rpm[i]), ias.valid[i] ? 1 : 0,
        f(ias.methods.differencing.rev_per_s[i]), f(ias.methods.hilbert.rev_per_s[i])].join(","));
    }
    return lines.join("\n") + "\n";
  }

  function cropFor(cx, cy, size, width, height) {
    size = Math.min(size, width, height);
    let x0 = Math.round(cx - (size - 1) / 2), y0 = Math.round(cy - (size - 1) / 2);
    x0 = Math.min(Math.max(x0, 0), width - size);
    y0 = Math.min(Math.max(y0, 0), height - size);
    return { x0, y0, size };
  }

  async function showFrame(i) {
    if (!state.ias) return;
    const { job, result } = state.ias;
    const frames = result.frames;
    if (!frames.length) return;
    i = Math.min(Math.max(i, 0), frames.length - 1);
    state.frameIndex = i;
    $("#frame-slider").value = i;
    const fr = frames[i];
    $("#frame-label").textContent = `${fr.index} of ${result.meta.n_frames}`;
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
    const deg = fr.angle_rad == null ? "–" : `${(fr.angle_rad * 180 / Math.PI).toFixed(1)}°`;
    const fit = fr.fitness || {};
    $("#frame-info").textContent = `t = ${fr.t_s.toFixed(3)} s · angle ${deg} · fitness outer ${fmtNum(fit.outer, 3)}` +
      `${fit.inner != null ? ", inner " + fmtNum(fit.inner, 3) : ""}${fit.logo != null ? ", logo " + fmtNum(fit.logo, 3) : ""}` +
      `${fr.flags && fr.flags.length ? " · " + fr.flags.join(", ") : ""}`;
  }

  // ---------------------------------------------------------------- 3. order spectrum
  function speedSpec() {
    const src = $("input[name=speed-src]:checked").value;
    if (src === "job") {
      const id = $("#speed-job-select").value;
      if (!id) throw new ApiProblem({ title: "No speed source", detail: "track a video first, or choose a tacho column or an rpm profile" });
      const off = parseFloat($("#speed-offset").value);
      return { job_id: id, time_offset_s: isFinite(off) ? off : 0 };
    }
    if (src === "tacho") {
      return { tacho_column: parseInt($("#tacho-column").value, 10), pulses_per_rev: parseInt($("#tacho-ppr").value, 10) };
    }
    const t = [], rpm = [];
    for (const line of $("#speed-profile").value.split(/\n/)) {
      const parts = line.trim().split(/[\s,;]+/).filter(Boolean);
      if (!parts.length) continue;
      if (parts.length < 2 || !isFinite(+parts[0]) || !isFinite(+parts[1])) {
        throw new ApiProblem({ title: "Invalid rpm profile", detail: `cannot read the line “${line.trim()}”: expected “time_s, rpm”` });
      }
      t.push(+parts[0]); rpm.push(+parts[1]);
    }
    return { t_s: t, rpm };
  }

  async function startOrders(ev) {
    ev.preventDefault();
    const section = $("#orders-section");
    showProblem(section, null);
    const file = $("#sig-file").files[0];
    const button = $("#orders-start");
    try {
      if (!file) throw new ApiProblem({ title: "No signal file", detail: "choose an accelerometer file (WAV, CSV/TXT or NPY)" });
      const params = { speed: speedSpec(), window: $("#ord-window").value, amplitude: $("#ord-amp").value, map: $("#ord-map").checked };
      const num = (sel) => { const v = $(sel).value.trim(); return v === "" ? null : Number(v); };
      if (num("#sig-fs") != null) params.fs = num("#sig-fs");
      if (num("#sig-column") != null) params.column = num("#sig-column");
      if (num("#ord-max") != null) params.max_order = num("#ord-max");
      if (num("#ord-res") != null) params.resolution = num("#ord-res");
      const form = new FormData();
      form.append("signal", file, file.name);
      form.append("params", new Blob([JSON.stringify(params)], { type: "application/json" }));
      button.disabled = true;
      resetBar("#orders-progress", "#orders-text");
      const ubar = $("#orders-upload-progress");
      const job = await xhrSend("POST", "/v1/order-spectra", form, {}, (done, total) => {
        ubar.max = total || file.size; ubar.value = done;
        $("#orders-upload-text").textContent = `${fmtBytes(done)} of ${fmtBytes(total || file.size)}`;
      });
      ubar.max = 1; ubar.value = 1;
      $("#orders-upload-text").textContent = `${fmtBytes(file.size)} uploaded`;
      refreshJobs();
      const bar = $("#orders-progress"), text = $("#orders-text");
      const final = await followJob(job.id, (p) => {
        bar.max = Math.max(1, p.total); bar.value = p.done;
        text.textContent = `${p.status}: step ${p.done} of ${p.total}`;
      });
      text.textContent = final.status;
      if (final.status === "succeeded") {
        bar.max = 1; bar.value = 1;
        showOrders(final, await getJSON(`/v1/jobs/${job.id}/result`));
      } else {
        showProblem(section, final.error || { title: `Job ${final.status}`, detail: `job ${job.id} ${final.status}` });
      }
    } catch (e) {
      showProblem(section, e);
    } finally {
      button.disabled = false;
      refreshJobs();
    }
  }

  function peaks(orders, amp, count) {
    const idx = [];
    for (let i = 0; i < amp.length; i++) {
      const a = amp[i];
      if (!isFinite(a)) continue;
      if ((i === 0 || a >= amp[i - 1]) && (i === amp.length - 1 || a > amp[i + 1])) idx.push(i);
    }
    idx.sort((a, b) => amp[b] - amp[a]);
    const out = [];
    const res = orders.length > 1 ? orders[1] - orders[0] : 1;
    for (const i of idx) {
      if (out.every((j) => Math.abs(orders[j] - orders[i]) > 2.5 * res)) out.push(i);
      if (out.length >= count) break;
    }
    return out;
  }

  function showOrders(job, result) {
    state.orders = { job, result };
    const box = $("#orders-result");
    box.hidden = false;
    $("#orders-placeholder").hidden = true;
    box.dataset.jobId = job.id;
    $("#orders-job").textContent = `job ${job.id}`;
    renderOrders();
  }

  function renderOrders() {
    if (!state.orders) return;
    const { result } = state.orders;
    const kind = result.amplitude_kind;
    const amax = Math.max(0, ...result.amplitude.filter((v) => isFinite(v)));
    const top = peaks(result.orders, result.amplitude, 6).filter((i) => result.amplitude[i] >= 0.01 * amax);
    const canvas = $("#spectrum-canvas");
    linePlot(canvas, {
      series: [{ x: result.orders, y: result.amplitude, color: COLORS.rec, width: 1.4, label: "amplitude" }],
      xLabel: "order (cycles per revolution)", yLabel: `amplitude (${kind})`,
      yRange: [0, extent([result.amplitude], 0.08)[1]],
      marks: top.filter((i) => result.amplitude[i] >= 0.05 * amax).slice(0, 3).map((i) => ({ x: result.orders[i], y: result.amplitude[i], label: `${result.orders[i].toFixed(2)}` })),
    });
    canvas.setAttribute("aria-label", `Order spectrum (${kind} amplitude, ${result.window} window) up to order ` +
      `${result.orders[result.orders.length - 1].toFixed(1)}; largest at order ${top.length ? result.orders[top[0]].toFixed(2) : "–"}`);
    $("#peaks-table tbody").replaceChildren(...top.map((i) => {
      const tr = document.createElement("tr");
      const a = document.createElement("td"); a.textContent = result.orders[i].toFixed(2);
      const b = document.createElement("td"); b.textContent = fmtNum(result.amplitude[i], 4);
      tr.append(a, b);
      return tr;
    }));
    const rows = [
      ["source", "Speed from", result.speed_source],
      ["revolutions", "Revolutions analysed", result.revolutions.toFixed(1)],
      ["resolution", "Resolution (orders)", fmtNum(result.resolution_orders, 4)],
      ["spr", "Samples per revolution", `${result.samples_per_rev}`],
      ["window", "Window, amplitude", `${result.window}, ${kind}`],
    ];
    $("#orders-summary").replaceChildren(...rows.flatMap(([key, label, value]) => {
      const dt = document.createElement("dt"); dt.textContent = label;
      const dd = document.createElement("dd"); dd.textContent = value; dd.dataset.stat = key;
      return [dt, dd];
    }));
    const hasMap = !!(result.map && result.map.orders && result.map.orders.length && result.map.rev_per_s.length);
    $("#map-block").hidden = !hasMap;
    if (hasMap) heatmap($("#map-canvas"), result.map);
  }

  function ordersCsv(result) {
    const lines = [`order,amplitude_${result.amplitude_kind}`];
    result.orders.forEach((o, i) => lines.push(`${o},${result.amplitude[i]}`));
    return lines.join("\n") + "\n";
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
      state.roiSource = "typed"; $("#roi-source").textContent = "ROI as typed."; drawPreview();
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
      return `t = ${ias.t_s[i].toFixed(3)} s · recommended ${ias.valid[i] ? v(ias.rev_per_s) : "–"} · ` +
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
})();
