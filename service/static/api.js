/* ordertrack page: the REST API of the same server (fetch with the API key, uploads with progress, SSE). */
import { $, KEY_STORE, state } from "./page.js";

// ---------------------------------------------------------------- API helpers
export class ApiProblem extends Error {
  constructor(p) {
    super(p.detail || p.title || "error");
    this.title = p.title || "Error";
    this.detail = p.detail || "";
    this.status = p.status || 0;
    this.type = p.type || "";
    this.errors = Array.isArray(p.errors) ? p.errors : null;
  }
}

export async function problemFrom(status, contentType, text) {
  if (contentType && contentType.includes("json")) {
    try {
      const body = JSON.parse(text);
      if (body && (body.title || body.detail)) return new ApiProblem({ status, ...body });
    } catch (e) { /* fall through */ }
  }
  const title = status ? `HTTP ${status}` : "Network error";
  return new ApiProblem({ status, title, detail: (text || "").slice(0, 300) || "the server did not answer" });
}

export function authHeaders() {
  return state.key ? { Authorization: "Bearer " + state.key } : {};
}

/** Ask for the API key (once; concurrent callers share the dialog). Resolves true when a key was given. */
export function askKey(reason) {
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

export async function on401(problem) {
  if (state.keyDeclined && !state.keyPrompt) return false;
  // a key was sent and refused: say so, the dialog must not look as if nothing happened
  const refused = Boolean(state.key);
  if (state.key) {
    state.key = null;
    sessionStorage.removeItem(KEY_STORE);
  }
  return askKey(refused
    ? "That key was not accepted by the server. Check it and enter it again (kept for this tab only)."
    : `${problem.title}: ${problem.detail}. Enter the server's API key (kept for this tab only).`);
}

/** fetch() with the key; a problem+json error is thrown as ApiProblem; 401 asks for the key and retries. */
export async function api(path, opts = {}) {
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

export const getJSON = async (path, opts) => (await api(path, opts)).json();

/** XHR upload with byte progress (fetch has none). Resolves the parsed JSON of a 2xx answer. */
export function xhrSend(method, url, body, headers, onProgress) {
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
export async function followJob(id, onProgress, signal) {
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
