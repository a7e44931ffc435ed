// Is the server there? The page's one answer, for the parts that need the server.
//
// "up" while the live stream is connected (and the page has caught up with it: main.js calls
// found() after the hello). When the stream drops, one HTTP probe (GET api/health, which needs
// no token, bounded by PROBE_TIMEOUT_MS) decides at once: no answer -> "down". A killed
// server's kernel closes its sockets, so the stream's close event and the refused probe come
// within milliseconds; a frozen one is caught by the stream's 8 s watchdog, then the probe's
// timeout. While the stream is away it probes every RETRY_MS: an answer while "down" calls
// onAnswer (main.js asks the stream to reconnect now rather than after its back-off), and
// only the stream's next hello makes it "up" again, so the run status shown then is the
// server's, not the one from before. An HTTP call elsewhere that got no answer can ask for a
// probe (suspect()), e.g. when the page loads while the stream has never connected.

const PROBE_TIMEOUT_MS = 4000; // long enough for a server busy with other work
const RETRY_MS = 1000;

/** True if GET api/health answers (any HTTP status: something answered) within timeoutMs. */
export async function probeHealth(timeoutMs = PROBE_TIMEOUT_MS) {
  try {
    await fetch("api/health", { cache: "no-store", signal: AbortSignal.timeout(timeoutMs) });
    return true;
  } catch {
    return false;
  }
}

/** "HH:MM:SS", 24-hour, the page's local time. */
export function clock(ms) {
  const d = new Date(ms);
  return [d.getHours(), d.getMinutes(), d.getSeconds()].map((v) => String(v).padStart(2, "0")).join(":");
}

export class Reach {
  constructor({ probe = probeHealth, onAnswer = () => {}, retryMs = RETRY_MS } = {}) {
    this.probe = probe;
    this.onAnswer = onAnswer;
    this.retryMs = retryMs;
    this.linked = false; // the stream is connected and the page caught up with it
    this.state = "up"; // until something says otherwise: the page itself just came from it
    this.since = Date.now(); // when the state last changed [ms since the epoch]
    this.probing = false;
    this.listeners = [];
  }

  get down() {
    return this.state === "down";
  }

  /** fn({state, since}) on every change. */
  onChange(fn) {
    this.listeners.push(fn);
  }

  set(state) {
    if (state === this.state) return;
    this.state = state;
    this.since = Date.now();
    for (const fn of this.listeners) fn({ state, since: this.since });
  }

  /** The stream is connected and its hello handled: the server is there. */
  found() {
    this.linked = true;
    this.set("up");
  }

  /** The stream dropped: probe now, and again every retryMs until found(). */
  lost() {
    this.linked = false;
    this.watch();
  }

  /** An HTTP call got no answer: probe, unless the stream says the server is there. */
  suspect() {
    if (!this.linked) this.watch();
  }

  async watch() {
    if (this.probing) return;
    this.probing = true;
    try {
      while (!this.linked) {
        const answered = await this.probe();
        if (this.linked) break;
        if (!answered) this.set("down");
        else if (this.down) this.onAnswer();
        await new Promise((resolve) => setTimeout(resolve, this.retryMs));
      }
    } finally {
      this.probing = false;
    }
  }
}
