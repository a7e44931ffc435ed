// Loop and stream health, small, in the top bar: the control loop's rate, how late its ticks
// started (p99 and max), overruns, on a network rig the link (round trip p99, ticks without a
// fresh sample, commands never answered), and the frames the server dropped for slow clients, from
// the stream's stats messages (and GET /api/stats once at load). Samples this page missed
// (a gap in the frame indices) are counted by the stream and shown beside them.

import { fmt } from "./dom.js";

/** Milliseconds for the bar: three decimals at most. */
function ms(v) {
  if (v === null || v === undefined) return "–";
  return v < 0.001 ? "<0.001 ms" : `${Number(v.toFixed(3))} ms`;
}

export class Health {
  constructor(node) {
    this.node = node;
    this.stats = null;
    this.lost = 0;
  }

  update(stats) {
    this.stats = stats;
    this.render();
  }

  setLost(samples) {
    this.lost = samples;
    this.render();
  }

  render() {
    const loop = this.stats?.loop;
    const clients = this.stats?.clients ?? [];
    const dropped = clients.reduce((sum, c) => sum + (c.frames_dropped ?? 0), 0);
    const parts = [];
    if (!loop || loop.rate_hz === null || loop.rate_hz === undefined) {
      parts.push("loop: no run yet");
    } else {
      parts.push(`loop ${fmt(loop.rate_hz)} Hz`);
      parts.push(`late p99 ${ms(loop.lateness_p99_ms)}, max ${ms(loop.lateness_max_ms)}`);
      parts.push(`overruns ${loop.overruns}`);
      if (loop.link) {
        parts.push(`rig rtt p99 ${ms(loop.link.rtt_p99_ms)}, stale ${loop.link.stale_ticks}, lost ${loop.link.lost}`);
      }
    }
    parts.push(`dropped frames ${dropped}`);
    if (this.lost > 0) parts.push(`missed here ${this.lost} samples`);
    this.node.textContent = parts.join(" · ");
    const link = loop?.link;
    const warn = (loop?.overruns ?? 0) > 0 || dropped > 0 || this.lost > 0
      || (link ? link.stale_ticks > 0 || link.garbage > 0 : false);
    this.node.classList.toggle("warn", warn);
    const detail = loop ? [
      `pace ${loop.pace ?? "–"}, ticks ${loop.ticks}, achieved ${fmt(loop.achieved_hz, 6)} Hz`,
      `lateness p50 ${ms(loop.lateness_p50_ms)}, p99 ${ms(loop.lateness_p99_ms)}, max ${ms(loop.lateness_max_ms)}`,
      `real-time priority: ${loop.realtime_priority ?? "–"}`,
      ...(link ? [
        `network rig: ${link.commands_sent} commands, ${link.samples_received} samples, ${link.lost} never answered`,
        `  ${link.stale_ticks} ticks without a fresh sample, ${link.samples_old} late or duplicated, ${link.garbage} garbage`,
        `  round trip p50 ${ms(link.rtt_p50_ms)}, p99 ${ms(link.rtt_p99_ms)}, max ${ms(link.rtt_max_ms)}`,
      ] : []),
      ...clients.map((c) => `stream client ${c.id}: ${c.frames_sent} frames sent, ${c.frames_dropped} dropped`),
    ] : [];
    this.node.title = ["control loop and stream health (GET /api/stats)", ...detail].join("\n");
  }
}
