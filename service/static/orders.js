/* ordertrack page: 3. the order spectrum of a signal (and its rpm-order map). */
import { $, fmtBytes, fmtNum, showProblem, state } from "./page.js";
import { ApiProblem, followJob, getJSON, xhrSend } from "./api.js";
import { extent, heatmap, linePlot } from "./plots.js";
import { COLORS, resetBar } from "./video.js";
import { refreshJobs } from "./app.js";

// ---------------------------------------------------------------- 3. order spectrum
export function speedSpec() {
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

export async function startOrders(ev) {
  ev.preventDefault();
  const section = $("#orders-section");
  showProblem(section, null);
  const file = $("#sig-file").files[0];
  const button = $("#orders-start");
  try {
    if (!file) throw new ApiProblem({ title: "No signal file", detail: "choose an accelerometer file (WAV, CSV/TXT or NPY)" });
    // only a WAV file carries its sample rate: ask before uploading the whole file for nothing
    const wav = /\.wav$/i.test(file.name) || (file.type || "").includes("wav");
    if (!wav && $("#sig-fs").value.trim() === "") {
      $("#sig-fs").focus();
      throw new ApiProblem({ title: "Sample rate needed", status: 422,
        detail: `${file.name} has no sample rate of its own (only WAV files do): give it in "Sample rate (Hz)"` });
    }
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

export function peaks(orders, amp, count) {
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

export function showOrders(job, result) {
  state.orders = { job, result };
  const box = $("#orders-result");
  box.hidden = false;
  $("#orders-placeholder").hidden = true;
  box.dataset.jobId = job.id;
  $("#orders-job").textContent = `job ${job.id}`;
  renderOrders();
}

export function renderOrders() {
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

export function ordersCsv(result) {
  const lines = [`order,amplitude_${result.amplitude_kind}`];
  result.orders.forEach((o, i) => lines.push(`${o},${result.amplitude[i]}`));
  return lines.join("\n") + "\n";
}
