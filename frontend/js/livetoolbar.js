// The live view's toolbar (index.html #view-live): the window select (2 … 30 s, or "run":
// the whole run), Follow (pressed while following), hold, and the note on what the page
// keeps (how much, from when, what was dropped beyond the 30 min bound, what is being
// fetched from the server).

/** Wire the toolbar's controls to the view (a LiveView). */
export function bindToolbar(view, { window: select, hold, follow }) {
  select.addEventListener("change", () => view.setWindow(select.value === "run" ? Infinity : Number(select.value)));
  hold.addEventListener("change", () => view.setHold(hold.checked));
  follow.addEventListener("click", () => view.followNow());
}

/** The note's text for a LiveRecord at rate_hz `rate`; `held`: the view is on hold. */
export function noteText(record, rate, held) {
  if (record.empty) return "";
  const s = (n) => `${(n / rate).toFixed(1)} s`;
  let text = `kept ${s(record.kept)} from t = ${s(record.first)}`;
  if (record.dropped > 0) text += ` (the oldest ${s(record.dropped)} dropped: at most ${s(record.maxSamples)} are kept)`;
  const missing = record.nextMissing();
  if (missing !== null) text += ` · fetching ${s(missing[1] - missing[0])} from the server…`;
  if (held) text += " · held";
  return text;
}
