// REST and WebSocket access to the ground station, with the bearer token kept for this tab (sessionStorage).
const KEY = "gcs-token";
export const API = "/api/v1";

export class Unauthorized extends Error {}

export class ApiError extends Error {
  constructor(status, detail) {
    super(typeof detail === "string" ? detail : JSON.stringify(detail));
    this.status = status;
    this.detail = detail;
  }
}

export const token = {
  get: () => sessionStorage.getItem(KEY) || "",
  set: (t) => sessionStorage.setItem(KEY, t),
  clear: () => sessionStorage.removeItem(KEY),
};

function headers(extra = {}) {
  const t = token.get();
  return t ? { ...extra, Authorization: `Bearer ${t}` } : extra;
}

export async function request(method, path, { body, type } = {}) {
  const init = { method, headers: headers(type ? { "Content-Type": type } : {}) };
  if (body !== undefined) init.body = body;
  const r = await fetch(API + path, init);
  if (r.status === 401) throw new Unauthorized("missing or wrong token");
  const isJson = (r.headers.get("content-type") || "").includes("json");
  const data = isJson ? await r.json() : await r.blob();
  if (!r.ok) throw new ApiError(r.status, isJson ? data.detail : r.statusText);
  return data;
}

export const get = (path) => request("GET", path);
export const post = (path, body, type) => request("POST", path, { body, type });

// a recorded file through fetch (the token is a header, which a plain link cannot send), saved by the browser
export async function download(path, filename) {
  const blob = await request("GET", path);
  const url = URL.createObjectURL(blob instanceof Blob ? blob : new Blob([JSON.stringify(blob, null, 2)]));
  const a = document.createElement("a");
  a.href = url;
  a.download = filename;
  document.body.append(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 10000);
}

// the telemetry WebSocket at `rate` Hz with the console's view; the browser cannot send headers here, so the
// token goes as ?token= (gcs/station/api/auth.py accepts it); close code 1008 means it was refused
export function telemetry(rate, onFrame, onState) {
  let ws = null;
  let stopped = false;
  let delay = 500;
  const open = () => {
    const proto = location.protocol === "https:" ? "wss" : "ws";
    const q = new URLSearchParams({ rate: String(rate), view: "console" });
    if (token.get()) q.set("token", token.get());
    ws = new WebSocket(`${proto}://${location.host}${API}/telemetry?${q}`);
    ws.onopen = () => { delay = 500; onState("open"); };
    ws.onmessage = (ev) => onFrame(JSON.parse(ev.data));
    ws.onclose = (ev) => {
      onState(ev.code === 1008 ? "refused" : "closed");
      if (!stopped && ev.code !== 1008) setTimeout(open, delay);
      delay = Math.min(delay * 2, 5000);
    };
    ws.onerror = () => {};  // onclose follows and reconnects
  };
  open();
  return { close() { stopped = true; if (ws) ws.close(); } };
}
