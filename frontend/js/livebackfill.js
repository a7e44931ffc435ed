// Backfill of the live view: the samples of the followed run the stream did not bring this
// page (those before it joined mid-run, or lost while it was disconnected), fetched from
// GET /api/runs/{id}/frames (docs/api.md), which answers the stored samples as the same qcs1
// frames the stream sends: they are split and decoded with the stream's decoder
// (stream.js decodeFrame) and written into the kept samples (liverecord.js), whose
// index-addressed chunks make the merge exact (no gap, no duplicate).
//
// The store commits samples at least every 0.5 s, so the newest samples the stream brought
// may not be stored yet: a range answered short is asked again (RETRY_MS later, from where
// the answer ended) until it is complete, the run changes, or MAX_IDLE_TRIES answers in a
// row brought nothing.

import { requestToken } from "./api.js";
import { decodeFrame } from "./stream.js";

const HEADER = 24;
const RETRY_MS = 400;
const MAX_IDLE_TRIES = 25;
export const CHANNELS_HEADER = "X-Qcs1-Channels";

async function get(url, retried = false) {
  const res = await fetch(url, { credentials: "same-origin", cache: "no-store" });
  if (res.status === 401 && !retried) {
    await requestToken();
    return get(url, true);
  }
  if (!res.ok) throw new Error(`${url}: HTTP ${res.status}`);
  return res;
}

/**
 * The frames of run `runId` for the samples [from, to), each passed to onFrame(frame,
 * channels) as it arrives (channels: the run's recorded column names, the frame's order).
 * Resolves to the number of samples received.
 */
export async function fetchFrames(runId, from, to, onFrame) {
  const upTo = to === null ? "" : `&to_index=${to}`; // null: what is stored now
  const res = await get(`api/runs/${runId}/frames?from_index=${from}${upTo}`);
  const channels = (res.headers.get(CHANNELS_HEADER) ?? "").split(",");
  const reader = res.body.getReader();
  let buf = new Uint8Array(1 << 20);
  let len = 0;
  let samples = 0;
  for (;;) {
    const { done, value } = await reader.read();
    if (done) break;
    if (len + value.length > buf.length) {
      const bigger = new Uint8Array(Math.max(2 * buf.length, len + value.length));
      bigger.set(buf.subarray(0, len));
      buf = bigger;
    }
    buf.set(value, len);
    len += value.length;
    let at = 0;
    while (len - at >= HEADER) {
      const view = new DataView(buf.buffer, buf.byteOffset + at, HEADER);
      const size = HEADER + 4 * view.getUint32(16, true) * view.getUint32(20, true);
      if (len - at < size) break;
      const frame = decodeFrame(buf.slice(at, at + size).buffer);
      samples += frame.nSamples;
      onFrame(frame, channels);
      at += size;
    }
    buf.copyWithin(0, at, len);
    len -= at;
  }
  if (len !== 0) throw new Error(`run ${runId} frames: ${len} bytes left over, not a whole frame`);
  return samples;
}

/** Fills what a record misses, one range at a time, for as long as the run is followed. */
export class Backfill {
  /**
   * @param record the LiveRecord
   * @param current () => the run id followed now (a change stops the backfill)
   * @param onWrite called after each frame written (to redraw)
   */
  constructor(record, current, onWrite) {
    this.record = record;
    this.current = current;
    this.onWrite = onWrite;
    this.busy = false;
    this.abandoned = ""; // the range given up on (never stored: e.g. after a storage trip)
    this.fetched = 0; // samples received by backfill, for this page's life
  }

  /**
   * The stored samples of the run from index `from` on, into the record: a run that ended
   * (drawn whole: from 0), or the tail a page missed while away when its run ended.
   */
  load(runId, from = 0) {
    if (this.busy) return;
    this.busy = true;
    fetchFrames(runId, from, null, (frame, channels) => this.write(runId, frame, channels))
      .catch((err) => console.warn("live backfill:", err.message))
      .finally(() => {
        this.busy = false;
        this.start(runId); // and any hole
      });
  }

  write(runId, frame, channels) {
    if (this.current() !== runId) return;
    const cols = this.record.channels.map((n) => {
      const i = channels.indexOf(n);
      return i < 0 ? null : frame.channels[i];
    });
    this.record.write(frame.firstIndex, frame.nSamples, cols);
    this.fetched += frame.nSamples;
    this.onWrite();
  }

  /** Start filling, unless already at it. */
  start(runId) {
    const missing = this.record.nextMissing();
    if (this.busy || missing === null || `${runId}:${missing}` === this.abandoned) return;
    this.busy = true;
    this.run(runId).catch((err) => console.warn("live backfill:", err.message)).finally(() => {
      this.busy = false;
    });
  }

  async run(runId) {
    let idle = 0;
    while (this.current() === runId && idle < MAX_IDLE_TRIES) {
      const missing = this.record.nextMissing();
      if (missing === null) return;
      const got = await fetchFrames(runId, missing[0], missing[1], (frame, channels) => this.write(runId, frame, channels));
      const still = this.record.nextMissing();
      const same = still !== null && still[0] === missing[0] && still[1] === missing[1];
      if (got === 0 || same) {
        idle += 1;
        await new Promise((r) => setTimeout(r, RETRY_MS));
      } else {
        idle = 0;
      }
    }
    const left = this.record.nextMissing();
    if (left !== null && this.current() === runId) this.abandoned = `${runId}:${left}`;
  }
}
