// The HTTP API of docs/api.md, as small async functions. Paths are relative to the page, so
// the dashboard also works behind a reverse proxy that serves it under a prefix.
//
// Every call resolves to the parsed JSON answer or throws an ApiError carrying the HTTP
// status and the server's `detail` (a sentence for 404/409, a list of {loc, msg, type}
// for 422). With an operator token on the server a 401 opens the token dialog once; the
// token goes into the cookie the server reads (a browser cannot put headers on a
// WebSocket), then the call is repeated. The cookie holds the token percent-encoded
// (encodeURIComponent), which the server decodes (server/auth.py): a token of any printable
// characters, ; , " spaces + / = % and non-ASCII among them, survives the cookie.
//
// Every call is same-origin: the browser adds this page's Origin to the POST and PATCH
// requests, the one origin the server lets change the rig besides those it is configured
// with (docs/safety.md, web origins); bodies are JSON, the only kind it takes.

export const TOKEN_COOKIE = "quartercar_token";

export class ApiError extends Error {
  constructor(status, detail) {
    super(typeof detail === "string" ? detail : `HTTP ${status}`);
    this.status = status;
    this.detail = detail;
  }

  /** The 422 entries as [{path: "road.height_m", msg}] (loc without "body"/"query"). */
  fieldErrors() {
    if (this.status !== 422 || !Array.isArray(this.detail)) return [];
    return this.detail.map((d) => {
      const loc = Array.isArray(d.loc) ? d.loc.slice(1) : [];
      return { path: loc.map(String).join("."), msg: String(d.msg ?? "invalid") };
    });
  }
}

let askToken = null; // () => Promise<void>, set by the page
let pendingToken = null;

/** The page's way of asking the operator for the token (a dialog). */
export function setTokenPrompt(fn) {
  askToken = fn;
}

/** Keep the token for this site: percent-encoded, since a cookie value cannot hold ; , or spaces. */
export function storeToken(token) {
  const secure = location.protocol === "https:" ? "; Secure" : "";
  document.cookie = `${TOKEN_COOKIE}=${encodeURIComponent(token)}; path=/; SameSite=Strict${secure}`;
}

/** Ask for the token once, however many calls got a 401 at the same time. */
export function requestToken() {
  if (askToken === null) return Promise.reject(new ApiError(401, "operator token required"));
  if (pendingToken === null) {
    pendingToken = askToken().finally(() => {
      pendingToken = null;
    });
  }
  return pendingToken;
}

/** One HTTP call of the API: {data (the JSON answer, or its text), headers}; an answer not
 * 2xx is an ApiError (status, detail); a 401 asks for the token once and repeats the call. */
export async function request(method, path, body, retried = false) {
  const init = { method, credentials: "same-origin", headers: {} };
  if (body !== undefined) {
    init.headers["Content-Type"] = "application/json";
    init.body = JSON.stringify(body);
  }
  const res = await fetch(path, init);
  if (res.status === 401 && !retried) {
    await requestToken();
    return request(method, path, body, true);
  }
  const text = await res.text();
  let data = null;
  if (text) {
    try {
      data = JSON.parse(text);
    } catch {
      data = text;
    }
  }
  if (!res.ok) throw new ApiError(res.status, data && data.detail !== undefined ? data.detail : data);
  return { data, headers: res.headers };
}

/** request()'s JSON answer alone. */
export async function call(method, path, body) {
  return (await request(method, path, body)).data;
}

function query(params) {
  const q = new URLSearchParams();
  for (const [k, v] of Object.entries(params)) if (v !== undefined && v !== null && v !== "") q.set(k, v);
  const s = q.toString();
  return s ? `?${s}` : "";
}

export const api = {
  health: () => call("GET", "api/health"),
  presets: () => call("GET", "api/presets"),
  params: () => call("GET", "api/params"),
  runs: (limit = 100) => call("GET", `api/runs${query({ limit })}`),
  run: (id) => call("GET", `api/runs/${id}`),
  csvUrl: (id) => `api/runs/${id}/csv`,
  async csv(id) {
    const res = await fetch(`api/runs/${id}/csv`, { credentials: "same-origin" });
    if (!res.ok) throw new ApiError(res.status, `CSV of run ${id}: HTTP ${res.status}`);
    return res.text();
  },
  start: (body) => call("POST", "api/runs", body),
  stop: (id) => call("POST", `api/runs/${id}/stop`),
  gains: (id, body) => call("PATCH", `api/runs/${id}/gains`, body),
  gainLimits: (id) => call("GET", `api/runs/${id}/gain-limits`),
  stats: () => call("GET", "api/stats"),
  modes: () => call("GET", "api/modes"),
  lqr: (weights) => call("GET", `api/lqr${query(weights)}`),
  bode: (weights, range) => call("GET", `api/bode${query({ ...weights, ...range })}`),
  runPsd: (id, params) => call("GET", `api/runs/${id}/psd${query(params)}`),
  runResponse: (id, params) => call("GET", `api/runs/${id}/response${query(params)}`),
  /** No token needed, never queued behind anything: keepalive lets it leave even as the page closes. */
  async estop() {
    const res = await fetch("api/estop", { method: "POST", keepalive: true });
    if (!res.ok) throw new ApiError(res.status, `e-stop: HTTP ${res.status}`);
    return res.json();
  },
};

/** The run statuses of docs/api.md; the first two hold the rig. */
export const LIVE_STATUSES = new Set(["queued", "running"]);
/** How a run's end event names its final status. */
export const END_EVENTS = { finished: "finished", stopped: "stopped", failed: "failed", estop: "estopped", trip: "tripped" };
