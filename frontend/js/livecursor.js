// The cursor readout of the live view: while the mouse is over a plot (the cursor is synced
// across all of them, uPlot cursor.sync), a box next to it gives the time and the value, with
// its unit, of every shown series of every panel at that time. Values are the kept samples
// themselves (liverecord.js) at the tick nearest the cursor, i = round(t · rate_hz), not the
// decimated points; the page shows them as received (only m -> mm for display).
//
// Hooks for tests: [data-testid=cursor-readout], with data-index (the tick) and data-t
// (seconds); one [data-ch=NAME] row per series, with data-value (the value in the channel's
// own SI unit, as a float32 received) and its text "label value unit".

import { el, fmt } from "./dom.js";

const OFFSET_PX = 14;

export class CursorReadout {
  /** @param root the element the box is placed in (positioned: relative) */
  constructor(root) {
    this.root = root;
    this.box = el("div", { class: "cursor-readout", "data-testid": "cursor-readout", role: "status", hidden: true });
    this.head = el("div", { class: "cr-time" });
    this.list = el("div", { class: "cr-rows" });
    this.box.append(this.head, this.list);
    root.append(this.box);
    this.rows = [];
  }

  /**
   * The series to read out: groups [{title, rows: [{ch, label, color, unit, display,
   * value: (i) => number}]}], rows of hidden series left out by the caller.
   */
  setRows(groups) {
    this.rows = [];
    this.list.replaceChildren();
    for (const g of groups) {
      if (g.rows.length === 0) continue;
      this.list.append(el("div", { class: "cr-group", text: g.title }));
      for (const r of g.rows) {
        const val = el("span", { class: "cr-val" });
        const row = el("div", { class: "cr-row", "data-ch": r.ch },
          el("i", { style: `background:${r.color}` }), el("span", { class: "cr-label", text: r.label }), val);
        this.list.append(row);
        this.rows.push({ ...r, node: row, val });
      }
    }
  }

  /**
   * Show the values at tick `index` (time t = index / rate), the box near the cursor at
   * (x, y) in the root's coordinates.
   */
  show(index, t, x, y) {
    this.box.dataset.index = String(index);
    this.box.dataset.t = String(t);
    this.head.textContent = `t = ${t.toFixed(3)} s`;
    for (const r of this.rows) {
      const v = r.value(index);
      r.node.dataset.value = String(v);
      r.val.textContent = Number.isNaN(v) ? "–" : `${fmt(v * r.display, 5)} ${r.unit}`;
    }
    this.box.hidden = false;
    const w = this.box.offsetWidth;
    const h = this.box.offsetHeight;
    const maxX = this.root.clientWidth - w - 4;
    const left = x + OFFSET_PX + w > this.root.clientWidth ? x - OFFSET_PX - w : x + OFFSET_PX;
    const top = Math.min(Math.max(4, y - h / 2), Math.max(4, this.root.clientHeight - h - 4));
    this.box.style.left = `${Math.max(4, Math.min(left, maxX))}px`;
    this.box.style.top = `${top}px`;
  }

  hide() {
    this.box.hidden = true;
  }
}
