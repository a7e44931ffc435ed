// The run-management calls of docs/api.md §Runs: a page of the run list with its total
// (the X-Total-Count header, which api.js's calls do not return), renaming and annotating
// (PATCH /api/runs/{id}), deleting (DELETE, 204), and the links of the CSV and of its JSON
// sidecar (GET /api/runs/{id}/metadata). Errors are api.js's ApiError (status, detail); a
// 401 asks for the token once (api.js requestToken) and the call is repeated.

import { request as send } from "./api.js";

/** GET /api/runs with {limit, offset, name, status, controller, since, until} -> {runs, total}. */
export async function listRuns(params) {
  const q = new URLSearchParams();
  for (const [k, v] of Object.entries(params)) if (v !== undefined && v !== null && v !== "") q.set(k, String(v));
  const { data, headers } = await send("GET", `api/runs?${q}`);
  const total = Number(headers.get("X-Total-Count"));
  return { runs: data, total: Number.isFinite(total) ? total : data.length };
}

/** PATCH /api/runs/{id} with {name?, notes?} -> the run as stored now. */
export async function editRun(id, changes) {
  return (await send("PATCH", `api/runs/${id}`, changes)).data;
}

/** DELETE /api/runs/{id}; throws ApiError 409 while the run is live, 404 once gone. */
export async function deleteRun(id) {
  await send("DELETE", `api/runs/${id}`);
}

export const csvUrl = (id) => `api/runs/${id}/csv`;
export const metadataUrl = (id) => `api/runs/${id}/metadata`;
