// Small line plots on a canvas: series [{label, color, x: [], y: []}], optional horizontal limit line and a vertical
// cursor line at x = cursor.
import { niceStep } from "./draw.js";

export function linePlot(canvas, { series, yLabel, xLabel, limit, logY = false, cursor = null, empty = "no data yet" }) {
  const g = canvas.getContext("2d");
  const dpr = window.devicePixelRatio || 1;
  const w = canvas.width;
  const h = canvas.height;
  const L = 44 * dpr, R = 8 * dpr, T = 18 * dpr, B = 26 * dpr;
  g.clearRect(0, 0, w, h);
  const f = (y) => (logY ? Math.log10(Math.max(y, 1e-6)) : y);
  let x0 = Infinity, x1 = -Infinity, y0 = logY ? Infinity : 0, y1 = -Infinity;
  for (const s of series) {
    for (let k = 0; k < s.x.length; k++) {
      if (s.y[k] === null || s.y[k] === undefined) continue;
      x0 = Math.min(x0, s.x[k]); x1 = Math.max(x1, s.x[k]);
      y0 = Math.min(y0, f(s.y[k])); y1 = Math.max(y1, f(s.y[k]));
    }
  }
  if (limit) { y1 = Math.max(y1, f(limit.y) * 1.1); }
  g.font = `${Math.round(11 * dpr)}px system-ui`;
  g.fillStyle = "#a8b6c4";
  if (!Number.isFinite(x0)) {
    g.fillText(empty, L, h / 2);
    return;
  }
  if (x1 === x0) x1 = x0 + 1;
  if (y1 <= y0) y1 = y0 + 1;
  const X = (x) => L + (x - x0) / (x1 - x0) * (w - L - R);
  const Y = (y) => h - B - (f(y) - y0) / (y1 - y0) * (h - T - B);
  const Yr = (v) => h - B - (v - y0) / (y1 - y0) * (h - T - B);
  g.strokeStyle = "#1c242d";
  const ys = niceStep((y1 - y0) / 4);
  for (let v = Math.ceil(y0 / ys) * ys; v <= y1 + 1e-9; v += ys) {
    g.beginPath(); g.moveTo(L, Yr(v)); g.lineTo(w - R, Yr(v)); g.stroke();
    g.fillText(logY ? `1e${v.toFixed(0)}` : `${+v.toFixed(3)}`, 2, Yr(v) + 4);
  }
  const xs = niceStep((x1 - x0) / 5);
  for (let v = Math.ceil(x0 / xs) * xs; v <= x1; v += xs) g.fillText(`${+v.toFixed(2)}`, X(v) - 6, h - 10 * dpr);
  g.fillText(yLabel, L, 12 * dpr);
  g.fillText(xLabel, w - R - g.measureText(xLabel).width, h - 1);
  if (limit) {
    g.strokeStyle = "#f85149";
    g.setLineDash([5 * dpr, 4 * dpr]);
    g.beginPath(); g.moveTo(L, Y(limit.y)); g.lineTo(w - R, Y(limit.y)); g.stroke();
    g.setLineDash([]);
    g.fillStyle = "#ff9a94";
    g.fillText(limit.label, w - R - g.measureText(limit.label).width, Y(limit.y) - 3);
  }
  g.lineWidth = 1.5 * dpr;
  let lx = L + 120 * dpr;
  for (const s of series) {
    g.strokeStyle = s.color;
    g.beginPath();
    let pen = false;
    for (let k = 0; k < s.x.length; k++) {
      if (s.y[k] === null || s.y[k] === undefined) { pen = false; continue; }
      if (pen) g.lineTo(X(s.x[k]), Y(s.y[k])); else g.moveTo(X(s.x[k]), Y(s.y[k]));
      pen = true;
    }
    g.stroke();
    g.fillStyle = s.color;
    g.fillText(s.label, lx, 12 * dpr);
    lx += g.measureText(s.label).width + 12 * dpr;
  }
  if (cursor !== null) {
    g.strokeStyle = "#ffffff";
    g.beginPath(); g.moveTo(X(cursor), T); g.lineTo(X(cursor), h - B); g.stroke();
  }
  g.lineWidth = 1;
}
