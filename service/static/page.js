/* ordertrack page: the state shared by the modules, DOM helpers, problem boxes, formatting, downloads. */
import { api, ApiProblem } from "./api.js";

export const KEY_STORE = "ordertrack.apiKey";
export const PREVIEW_HEAD_BYTES = 64 * 1024 * 1024; // large files: try the first 64 MiB for the preview
export const $ = (sel, root = document) => root.querySelector(sel);
export const $$ = (sel, root = document) => Array.from(root.querySelectorAll(sel));

export const state = {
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
  hiddenSeries: new Set(), // speed-plot methods switched off in its legend (keys of renderIas' series)
};
window.ordertrack = state; // for debugging and the browser tests


// ---------------------------------------------------------------- problems
export function sectionOf(el) { return el.closest("section"); }

export function showProblem(section, err) {
  const box = $(".problem", section);
  if (!err) { box.hidden = true; box.replaceChildren(); return; }
  // an ApiProblem, a job's stored problem (a plain {title, detail}) or any other error
  const p = err instanceof ApiProblem ? err
    : err && typeof err === "object" && (err.title || err.detail) ? new ApiProblem(err)
      : new ApiProblem({ title: "Error", detail: String((err && err.message) || err) });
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
export const fmtBytes = (n) => n < 1024 ? `${n} B` : n < 1048576 ? `${(n / 1024).toFixed(1)} KiB`
  : n < 1073741824 ? `${(n / 1048576).toFixed(1)} MiB` : `${(n / 1073741824).toFixed(2)} GiB`;
export const unitLabel = () => (state.unit === "rpm" ? "rpm" : "rev/s");
export const speedVal = (revs) => (revs == null ? null : state.unit === "rpm" ? revs * 60 : revs);
export const fmtSpeed = (v) => (v == null || !isFinite(v) ? "–" : state.unit === "rpm" ? v.toFixed(1) : v.toFixed(3));
export const fmtTime = (iso) => {
  if (!iso) return "";
  const d = new Date(iso);
  return isNaN(d) ? iso : d.toLocaleString([], { month: "short", day: "numeric", hour: "2-digit", minute: "2-digit", second: "2-digit" });
};
export function fmtNum(v, digits = 4) {
  if (v == null || !isFinite(v)) return "–";
  const a = Math.abs(v);
  if (a !== 0 && (a < 1e-3 || a >= 1e5)) return v.toExponential(digits - 1);
  return Number(v.toPrecision(digits)).toString();
}

export function download(name, blob) {
  const url = URL.createObjectURL(blob);
  const a = document.createElement("a");
  a.href = url;
  a.download = name;
  document.body.append(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 10000);
}

export async function downloadFrom(section, path, name) {
  try {
    const r = await api(path);
    download(name, await r.blob());
  } catch (e) {
    showProblem(section, e);
  }
}
