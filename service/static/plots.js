/* ordertrack page: line plots and the rpm-order heat map on <canvas>. */
import { $, fmtNum, speedVal, unitLabel } from "./page.js";

// ---------------------------------------------------------------- plotting (canvas)
export function niceStep(span, n) {
  const raw = (span || 1) / n;
  const mag = Math.pow(10, Math.floor(Math.log10(raw)));
  const f = raw / mag;
  return (f >= 7.5 ? 10 : f >= 3.5 ? 5 : f >= 1.5 ? 2 : 1) * mag;
}
export function ticks(lo, hi, n) {
  const step = niceStep(hi - lo, n);
  const out = [];
  for (let v = Math.ceil(lo / step) * step; v <= hi + step * 1e-9; v += step) out.push(Math.abs(v) < step * 1e-9 ? 0 : v);
  const dec = Math.max(0, -Math.floor(Math.log10(step) + 1e-9));
  return { values: out, fmt: (v) => v.toFixed(Math.min(dec, 6)) };
}
export function extent(arrays, pad) {
  let lo = Infinity, hi = -Infinity;
  for (const a of arrays) for (const v of a) if (v != null && isFinite(v)) { if (v < lo) lo = v; if (v > hi) hi = v; }
  if (!isFinite(lo)) return [0, 1];
  if (hi === lo) { const d = Math.abs(lo) * 0.1 || 1; return [lo - d, hi + d]; }
  const d = (hi - lo) * pad;
  return [lo - d, hi + d];
}

export function setupCanvas(canvas) {
  const dpr = window.devicePixelRatio || 1;
  const w = canvas.clientWidth || 600, h = canvas.clientHeight || 300;
  canvas.width = Math.round(w * dpr);
  canvas.height = Math.round(h * dpr);
  const ctx = canvas.getContext("2d");
  ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  return { ctx, w, h };
}

/** A line plot: series [{x, y, color, width, label, alpha}] (null y breaks a line). */
export function linePlot(canvas, { series, xLabel, yLabel, xRange, yRange, marks }) {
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
export function nearest(xs, v) {
  let lo = 0, hi = xs.length - 1;
  while (hi - lo > 1) { const mid = (lo + hi) >> 1; if (xs[mid] < v) lo = mid; else hi = mid; }
  return Math.abs(xs[lo] - v) <= Math.abs(xs[hi] - v) ? lo : hi;
}

export function hoverReadout(canvas, out, describe) {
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
export const CMAP = [[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]];
export function cmap(t) {
  t = Math.min(1, Math.max(0, t)) * (CMAP.length - 1);
  const i = Math.min(CMAP.length - 2, Math.floor(t)), f = t - i;
  return CMAP[i].map((c, k) => Math.round(c + (CMAP[i + 1][k] - c) * f));
}

export function heatmap(canvas, map) {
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
