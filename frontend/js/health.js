// Loop and stream health, small, in the top bar: on a network rig first the link (a link
// trip's reason; the windowed median round trip and loss against the limits the server
// reports, ticks without a fresh sample), then the control loop's rate, how late its ticks
// started (p99 and max), overruns, and the frames the server dropped for slow clients, from
// the stream's stats messages (and GET /api/stats once at load). Samples this page missed
// (a gap in the frame indices) are counted by the stream and shown beside them. The page
// computes nothing: every figure and limit is the server's (docs/api.md, loop.link).
// In the bar the figures wrap onto a second line where the bar is narrow (the last ones are
// cut beyond that); the title has all of them and the details.

import { el, fmt } from "./dom.js";

/** Milliseconds for the bar: three decimals at most. */
function ms(v) {
  if (v === null || v === undefined) return "–";
  return v < 0.001 ? "<0.001 ms" : `${Number(v.toFixed(3))} ms`;
}

/** A fraction as a percentage, three significant digits. */
function pct(v) {
  if (v === null || v === undefined) return "–";
  return `${Number((v * 100).toPrecision(3))} %`;
}

/** The round trip the link may not reach: the gains' delay limit if the server gave one
 * (it is below max_rtt_ms), else the rig file's max_rtt_ms. */
function rttLimit(link) {
  return link.delay_limit_ms ?? link.max_rtt_ms;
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
    const link = loop?.link;
    if (link) {
      if (link.trip) parts.push(`link trip: ${link.trip}`);
      parts.push(`link rtt ${ms(link.window_rtt_p50_ms)} (limit ${ms(rttLimit(link))})`);
      parts.push(`loss ${pct(link.window_loss)} (limit ${pct(link.max_loss_fraction)})`);
      parts.push(`stale ${link.stale_ticks}`);
    }
    if (!loop || loop.rate_hz === null || loop.rate_hz === undefined) {
      parts.push("loop: no run yet");
    } else {
      parts.push(`loop ${fmt(loop.rate_hz)} Hz`);
      parts.push(`late p99 ${ms(loop.lateness_p99_ms)}, max ${ms(loop.lateness_max_ms)}`);
      parts.push(`overruns ${loop.overruns}`);
    }
    parts.push(`dropped frames ${dropped}`);
    if (this.lost > 0) parts.push(`missed here ${this.lost} samples`);
    // one span per figure: the bar wraps between figures (two lines at most, the most
    // important first), never inside one; the whole text and the details are in the title
    const spans = parts.flatMap((text, i) => [i > 0 ? " · " : "", el("span", { class: "part", text })]);
    this.node.replaceChildren(...spans.filter((x) => x !== ""));
    const tripped = Boolean(link?.trip);
    const warn = (loop?.overruns ?? 0) > 0 || dropped > 0 || this.lost > 0
      || (link ? link.stale_ticks > 0 || link.garbage > 0 || link.unauthenticated > 0
        || link.wrong_session > 0 : false);
    this.node.classList.toggle("bad", tripped);
    this.node.classList.toggle("warn", warn && !tripped);
    const detail = loop ? [
      `pace ${loop.pace ?? "–"}, ticks ${loop.ticks}, achieved ${fmt(loop.achieved_hz, 6)} Hz`,
      `lateness p50 ${ms(loop.lateness_p50_ms)}, p99 ${ms(loop.lateness_p99_ms)}, max ${ms(loop.lateness_max_ms)}`,
      `real-time priority: ${loop.realtime_priority ?? "–"}`,
      ...(link ? [
        `network rig: ${link.commands_sent} commands, ${link.samples_received} samples, ${link.lost} never answered`,
        `  ${link.stale_ticks} ticks without a fresh sample, ${link.samples_old} late, duplicated or replayed, ${link.garbage} garbage`,
        `  refused: ${link.unauthenticated} with another key or altered, ${link.wrong_session} of another session`,
        `  round trip p50 ${ms(link.rtt_p50_ms)}, p99 ${ms(link.rtt_p99_ms)}, max ${ms(link.rtt_max_ms)}`,
        `  last ${link.window_s} s: round trip p50 ${ms(link.window_rtt_p50_ms)}, p99 ${ms(link.window_rtt_p99_ms)}, max ${ms(link.window_rtt_max_ms)}; loss ${pct(link.window_loss)} (${link.window_lost} of ${link.window_commands} commands)`,
        `  delay ${link.delay_ticks} periods (start probe ${ms(link.start_rtt_ms)}); the gains are stable up to ${link.delay_margin_ticks} periods`,
        `  limits: round trip ${ms(rttLimit(link))} (link.max_rtt_ms ${link.max_rtt_ms}), loss ${pct(link.max_loss_fraction)} (link.max_loss_fraction)`,
        ...(link.trip ? [`  trip: ${link.trip}`] : []),
      ] : []),
      ...clients.map((c) => `stream client ${c.id}: ${c.frames_sent} frames sent, ${c.frames_dropped} dropped`),
    ] : [];
    this.node.title = ["control loop and stream health (GET /api/stats)", parts.join(" · "), ...detail].join("\n");
  }
}
