// The qcs1 live stream (docs/stream-protocol.md): WebSocket /api/stream, JSON text messages
// and binary sample frames. Reconnects by itself (backoff 0.25 s to 3 s) and reports the
// connection state, so the page can say when it is disconnected and carry on after a
// server restart. A connection that goes silent for WATCHDOG_MS is treated as dead: the
// server sends stats every 0.5 s while a client is connected, so silence means a dead link.
// The "state" handlers hear of a lost connection in the close event itself (a killed
// server's sockets close at once), not only from the watchdog.

const QCS1_MAGIC = 0x31534351; // "QCS1" read as a little-endian uint32
const QCS1_HEADER_SIZE = 24;
const HOST_IS_LITTLE_ENDIAN = new Uint8Array(new Uint16Array([1]).buffer)[0] === 1;
const PING_MS = 10000;
const WATCHDOG_MS = 8000;
const BACKOFF_MIN_MS = 250;
const BACKOFF_MAX_MS = 3000;

/** qcs1 binary frame -> {runId, firstIndex, nSamples, nChannels, channels: Float32Array[]} */
export function decodeFrame(buffer) {
  if (buffer.byteLength < QCS1_HEADER_SIZE) throw new Error(`qcs1: frame too short (${buffer.byteLength} bytes)`);
  const view = new DataView(buffer);
  if (view.getUint32(0, true) !== QCS1_MAGIC) throw new Error("qcs1: wrong magic");
  const runId = view.getUint32(4, true);
  const firstIndex = Number(view.getBigUint64(8, true)); // exact below 2**53
  const nSamples = view.getUint32(16, true);
  const nChannels = view.getUint32(20, true);
  if (nSamples < 1 || nSamples > 1000000 || nChannels < 1 || nChannels > 1024) {
    throw new Error(`qcs1: bad shape ${nChannels} x ${nSamples}`);
  }
  if (buffer.byteLength !== QCS1_HEADER_SIZE + 4 * nChannels * nSamples) {
    throw new Error(`qcs1: length ${buffer.byteLength} does not match the header`);
  }
  const channels = [];
  for (let c = 0; c < nChannels; c++) {
    const offset = QCS1_HEADER_SIZE + 4 * c * nSamples;
    if (HOST_IS_LITTLE_ENDIAN) {
      channels.push(new Float32Array(buffer, offset, nSamples));
    } else {
      const values = new Float32Array(nSamples);
      for (let j = 0; j < nSamples; j++) values[j] = view.getFloat32(offset + 4 * j, true);
      channels.push(values);
    }
  }
  return { runId, firstIndex, nSamples, nChannels, channels };
}

export function streamUrl(base = location.href) {
  const url = new URL("api/stream", base);
  url.protocol = url.protocol === "https:" ? "wss:" : "ws:";
  return url.href;
}

/**
 * One live-stream connection that keeps itself open.
 *
 * Handlers (stream.on(type, fn)): "state" ({connected, since}), "hello", "run_started",
 * "event", "stats" (the JSON messages as sent), "frame" (a decoded frame of the current
 * run, with `gap`: samples lost just before it), "unauthorized" (closed with 4401: the
 * server has a token and the cookie is missing), "protocol_error" (a message it cannot read).
 */
export class Stream {
  constructor(url = streamUrl()) {
    this.url = url;
    this.handlers = new Map();
    this.ws = null;
    this.connected = false;
    this.current = null; // the last hello / run_started
    this.nextIndex = null;
    this.lostSamples = 0; // over this page's life, all runs
    this.hellos = 0;
    this.backoff = BACKOFF_MIN_MS;
    this.lastMessageAt = 0;
    this.timers = { reconnect: null, ping: null, watchdog: null };
  }

  on(type, fn) {
    if (!this.handlers.has(type)) this.handlers.set(type, []);
    this.handlers.get(type).push(fn);
    return this;
  }

  emit(type, payload) {
    for (const fn of this.handlers.get(type) ?? []) {
      try {
        fn(payload);
      } catch (err) {
        console.error(`stream ${type} handler:`, err);
      }
    }
  }

  start() {
    if (this.ws === null) this.open();
  }

  /** Drop the connection now and open a new one (e.g. after the token was given). */
  reconnect() {
    clearTimeout(this.timers.reconnect);
    if (this.ws !== null) this.ws.close();
    else this.open();
  }

  /** The server answers again: try now rather than after the back-off (a connection being
   * opened is left to finish). */
  hurry() {
    if (this.ws !== null) return;
    this.backoff = BACKOFF_MIN_MS;
    this.open();
  }

  open() {
    clearTimeout(this.timers.reconnect);
    const ws = new WebSocket(this.url);
    ws.binaryType = "arraybuffer";
    this.ws = ws;
    ws.onopen = () => {
      this.backoff = BACKOFF_MIN_MS;
      this.lastMessageAt = performance.now();
      this.timers.ping = setInterval(() => this.send({ type: "ping" }), PING_MS);
      this.timers.watchdog = setInterval(() => {
        if (performance.now() - this.lastMessageAt > WATCHDOG_MS) ws.close();
      }, 1000);
    };
    ws.onmessage = (message) => {
      this.lastMessageAt = performance.now();
      if (typeof message.data === "string") this.onText(message.data);
      else this.onBinary(message.data);
    };
    ws.onclose = (event) => {
      clearInterval(this.timers.ping);
      clearInterval(this.timers.watchdog);
      if (this.ws === ws) this.ws = null;
      if (this.connected) {
        this.connected = false;
        this.emit("state", { connected: false, since: Date.now() });
      }
      if (event.code === 4401) {
        this.emit("unauthorized", {});
        return; // the page reconnects once it has the token
      }
      this.timers.reconnect = setTimeout(() => this.open(), this.backoff);
      this.backoff = Math.min(BACKOFF_MAX_MS, this.backoff * 2);
    };
    ws.onerror = () => {}; // a close event follows and schedules the next try
  }

  send(message) {
    if (this.ws !== null && this.ws.readyState === WebSocket.OPEN) this.ws.send(JSON.stringify(message));
  }

  onText(text) {
    let msg;
    try {
      msg = JSON.parse(text);
    } catch {
      this.emit("protocol_error", { message: "a text message that is not JSON" });
      return;
    }
    switch (msg.type) {
      case "hello":
      case "run_started":
        if (msg.protocol !== "qcs1") {
          this.emit("protocol_error", { message: `unknown protocol ${msg.protocol}` });
          this.ws?.close();
          return;
        }
        this.current = msg;
        this.nextIndex = null;
        if (msg.type === "hello") {
          this.hellos += 1;
          this.connected = true;
          this.emit("state", { connected: true, since: Date.now() });
        }
        this.emit(msg.type, msg);
        break;
      case "event":
      case "stats":
        this.emit(msg.type, msg);
        break;
      case "error":
        console.warn("qcs1:", msg.message);
        break;
      default:
        break; // pong, or a type this client does not know
    }
  }

  onBinary(buffer) {
    let frame;
    try {
      frame = decodeFrame(buffer);
    } catch (err) {
      this.emit("protocol_error", { message: err.message });
      return;
    }
    const cur = this.current;
    if (cur === null || cur.run === null || frame.runId !== cur.run.id) return;
    frame.gap = 0;
    if (this.nextIndex !== null && frame.firstIndex > this.nextIndex) {
      frame.gap = frame.firstIndex - this.nextIndex;
      this.lostSamples += frame.gap;
    }
    this.nextIndex = frame.firstIndex + frame.nSamples;
    this.emit("frame", frame);
  }
}
