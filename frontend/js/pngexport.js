// PNG export of a uPlot chart. uPlot draws axes, series, limits and markers on one canvas
// (only its legend is HTML), so the PNG is that canvas, on a white background, with the
// plot's title written above it, at the device's pixel ratio.

import { downloadBlob, el } from "./dom.js";

const TITLE_PX = 18;

/** The chart `u` (a uPlot) as a PNG Blob, `title` above it. */
export function pngBlob(u, title = "") {
  const src = u.ctx.canvas;
  const dpr = window.devicePixelRatio || 1;
  const head = title ? Math.round(TITLE_PX * dpr) : 0;
  const out = document.createElement("canvas");
  out.width = src.width;
  out.height = src.height + head;
  const ctx = out.getContext("2d");
  ctx.fillStyle = "#ffffff";
  ctx.fillRect(0, 0, out.width, out.height);
  if (title) {
    ctx.fillStyle = "#111827";
    ctx.font = `600 ${Math.round(12 * dpr)}px system-ui, sans-serif`;
    ctx.textBaseline = "middle";
    ctx.fillText(title, Math.round(6 * dpr), head / 2);
  }
  ctx.drawImage(src, 0, head);
  return new Promise((resolve, reject) => {
    out.toBlob((blob) => (blob ? resolve(blob) : reject(new Error("the browser made no PNG"))), "image/png");
  });
}

/** Download the chart as `filename` (a .png name). */
export async function savePng(u, title, filename) {
  downloadBlob(filename, await pngBlob(u, title));
}

/**
 * A small "PNG" button that saves the chart `getPlot()` returns (null: nothing to save yet).
 * It carries data-testid="png-export" and data-plot=`name`, the file is `name`.png.
 */
export function pngButton(getPlot, title, name) {
  const button = el("button", {
    type: "button", class: "png-export", "data-testid": "png-export", "data-plot": name,
    title: `Save this plot as ${name}.png`, text: "PNG",
  });
  button.addEventListener("click", () => {
    const u = getPlot();
    if (u) savePng(u, typeof title === "function" ? title() : title, `${name}.png`);
  });
  return button;
}
