// PermWeb viewer: the picture is the control. Drag rotates like a trackball (mouse, touch),
// arrow keys step, the wheel or a pinch zooms, double-click resets; frames come over the
// WebSocket /api/v1/stream (HTTP POST /api/v1/render if the socket fails): drafts while
// dragging, the full-quality frame REFINE_MS after the last movement. The form holds every
// parameter and is live; the whole view state is in the URL. window.permweb exposes the
// frames shown (seq, quality, ...) for the browser tests.
(function () {
  "use strict";
  const F = window.permwebForm;
  const form = F.form;
  const img = document.getElementById("image");
  const frame = document.getElementById("frame");
  const timing = document.getElementById("timing");
  const quality = document.getElementById("quality");
  const stages = document.getElementById("stages");
  const errorBox = document.getElementById("error");
  const opacity = document.getElementById("opacity");
  const encoding = document.getElementById("encoding");
  const wlOn = document.getElementById("wl-on");
  const wlCenter = document.getElementById("wl-center");
  const wlWidth = document.getElementById("wl-width");
  // from Python (web/pages.py viewer_config): the zoom registry range, the pause, the draft rule
  const CONFIG = JSON.parse(document.getElementById("viewer-config").textContent);
  const REFINE_MS = CONFIG.refine_ms, ZOOM_MIN = CONFIG.zoom_min, ZOOM_MAX = CONFIG.zoom_max;
  const DEG_PER_PX = 0.5, KEY_STEP_DEG = 5;
  const PAGE_KEYS = ["opacity", "encoding"];  // view state of the page beyond the form's fields
  const state = { frames: [], arrived: [], shown: -1, errorSeq: 0, seq: 0, last: null, inflight: null, queued: null, transport: "websocket", volumes: {} };
  window.permweb = state;

  // ---- rotation: R = Rz(rz) Ry(ry) Rx(rx) (renderer/view.py), degrees <-> matrix ----
  const rad = (d) => d * Math.PI / 180, deg = (r) => r * 180 / Math.PI;
  function mul(a, b) {
    return a.map((row, i) => [0, 1, 2].map((j) => row[0] * b[0][j] + row[1] * b[1][j] + row[2] * b[2][j]));
  }
  function fromAngles(rx, ry, rz) {
    const [cx, sx, cy, sy, cz, sz] = [Math.cos(rad(rx)), Math.sin(rad(rx)), Math.cos(rad(ry)), Math.sin(rad(ry)), Math.cos(rad(rz)), Math.sin(rad(rz))];
    const X = [[1, 0, 0], [0, cx, -sx], [0, sx, cx]], Y = [[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]], Z = [[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]];
    return mul(Z, mul(Y, X));
  }
  function toAngles(R) {
    const ry = Math.asin(Math.max(-1, Math.min(1, -R[2][0])));
    if (Math.abs(R[2][0]) < 0.999999) return [deg(Math.atan2(R[2][1], R[2][2])), deg(ry), deg(Math.atan2(R[1][0], R[0][0]))];
    return [deg(Math.atan2(-R[1][2], R[1][1])), deg(ry), 0];  // gimbal lock: fold rz into rx
  }
  function axisAngle(ax, ay, az, a) {  // Rodrigues, unit axis, radians
    const c = Math.cos(a), s = Math.sin(a), t = 1 - c;
    return [[t * ax * ax + c, t * ax * ay - s * az, t * ax * az + s * ay],
            [t * ax * ay + s * az, t * ay * ay + c, t * ay * az - s * ax],
            [t * ax * az - s * ay, t * ay * az + s * ax, t * az * az + c]];
  }
  const field = (n) => form.elements[n];
  const num = (n) => Number(field(n).value || field(n).dataset.default || 0);
  const round3 = (v) => Math.round(v * 1000) / 1000;
  // Screen x right, y down, rays along +z: a drag by (dx, dy) px turns the front of the
  // volume the same way, about the screen axis (dy, -dx, 0).
  function turn(dx, dy) {
    const len = Math.hypot(dx, dy);
    if (!len) return;
    const D = axisAngle(dy / len, -dx / len, 0, rad(len * DEG_PER_PX));
    const [rx, ry, rz] = toAngles(mul(D, fromAngles(num("rx"), num("ry"), num("rz"))));
    field("rx").value = round3(rx); field("ry").value = round3(ry); field("rz").value = round3(rz);
  }
  function zoomBy(f) {
    field("zoom").value = round3(Math.min(ZOOM_MAX, Math.max(ZOOM_MIN, num("zoom") * f)));
  }

  // ---- the view message: the form's fields (typed), the page's opacity scale, seq ----
  function view(draft) {
    const v = {};
    for (const el of form.elements) {
      if (!el.name) continue;
      if (el.type === "checkbox") v[el.name] = el.checked;
      else if (el.value !== "") v[el.name] = el.type === "number" ? Number(el.value) : el.value;
    }
    const windowed = v.window_center !== undefined && v.window_width !== undefined;
    if (windowed) delete v.tf;
    const s = Number(opacity.value);
    const presets = (state.volumes[v.volume] || {}).presets || [];
    const p = presets.find((x) => x.name === v.tf);
    if (!windowed && p && s !== 1) v.tf = p.points.map(([x, r, g, b, a]) => [x, r, g, b, Math.min(1, a * s)]);
    delete v.format;  // the API's download format; the stream has its own encoding
    v.seq = ++state.seq;
    v.draft = draft;
    v.calibrate = state.calibrate;
    v.format = encoding.value;
    return v;
  }

  // ---- URL: the whole view state ----
  function writeUrl() {
    const q = new URLSearchParams();
    for (const el of form.elements) {
      if (!el.name) continue;
      const val = el.type === "checkbox" ? String(el.checked) : el.value;
      if (val !== "" && val !== el.dataset.default && !(el.type === "number" && Number(val) === Number(el.dataset.default))) q.set(el.name, val);
    }
    if (opacity.value !== "1") q.set("opacity", opacity.value);
    if (encoding.value !== "png") q.set("encoding", encoding.value);
    if (!state.calibrate) q.set("calibrate", "false");
    history.replaceState(null, "", q.toString() ? "?" + q.toString() : location.pathname);
  }
  function readUrl() {
    const q = new URLSearchParams(location.search);
    state.calibrate = q.get("calibrate") !== "false";  // false: drafts keep the rule (no background calibration)
    for (const [k, val] of q) {
      if (k === "calibrate") continue;
      if (PAGE_KEYS.includes(k)) { document.getElementById(k).value = val; continue; }
      const el = field(k);
      if (!el || !el.name) continue;
      if (el.type === "checkbox") el.checked = val === "true"; else el.value = val;
    }
    wlOn.checked = field("window_center").value !== "" && field("window_width").value !== "";
  }

  // ---- transport: the socket, or HTTP when it fails; one frame in flight, newest wins ----
  let ws = null;
  function connect() {
    return new Promise((resolve) => {
      let sock;
      try { sock = new WebSocket((location.protocol === "https:" ? "wss://" : "ws://") + location.host + "/api/v1/stream"); }
      catch (e) { state.transport = "http"; return resolve(); }
      sock.binaryType = "blob";
      let meta = null, opened = false;
      sock.onopen = () => { opened = true; ws = sock; state.transport = "websocket"; resolve(); };
      sock.onmessage = (ev) => {
        if (typeof ev.data === "string") {
          const m = JSON.parse(ev.data);
          if (m.type === "frame") { meta = m; return; }
          return answered(m);
        }
        if (meta) { const m = meta; meta = null; show(m, ev.data); answered(m); }
      };
      sock.onclose = sock.onerror = () => {
        if (ws === sock) ws = null;
        state.transport = "http";
        if (!opened) return resolve();
        const v = state.last;  // the socket died with a view unanswered: HTTP takes it
        if (v && state.shown < v.seq) submit(Object.assign({}, v, { seq: ++state.seq }));
      };
    });
  }
  // Over the socket every view goes at once (the server keeps one frame in flight and drops
  // superseded views); over HTTP this page keeps one request in flight, newest waiting.
  function submit(v) {
    state.last = v;
    if (ws && ws.readyState === WebSocket.OPEN) return ws.send(JSON.stringify(v));
    if (state.inflight) { state.queued = v; return; }
    state.inflight = v;
    http(v);
  }
  function answered(m) {
    state.inflight = null;
    if (m.type === "busy") {
      timing.textContent = "busy, retrying";
      quality.textContent = "";
      setTimeout(() => {
        const v = state.last;
        if (v && v.seq === m.seq && !state.queued) submit(Object.assign({}, v, { seq: ++state.seq }));
      }, 1000 * (m.retry_after || 1));
    } else if (m.type === "error" || m.type === "failed") {
      state.errorSeq = Math.max(state.errorSeq, m.seq || 0);
      errorBox.textContent = (m.status ? m.status + ": " : "") + (m.message || (typeof m.detail === "string" ? m.detail : JSON.stringify(m.detail, null, 2)));
      errorBox.hidden = false;
      timing.textContent = "Render failed.";
    }
    if (state.queued) { const q = state.queued; state.queued = null; submit(q); }
  }
  async function http(v) {
    const body = Object.assign({}, v);
    const meta = { type: "frame", seq: v.seq, quality: v.draft ? "draft" : "full", transport: "http" };
    delete body.seq; delete body.draft; delete body.calibrate; body.format = "png";
    if (v.draft) {  // the stream's rule (web/stream.py DRAFT_RULE), sampling never raised
      const rule = CONFIG.draft_rule;
      Object.assign(body, rule, { sampling: Math.min(rule.sampling, body.sampling || 1) });
      delete body.size; meta.setting = CONFIG.draft_rule_label;
    }
    else meta.setting = "as given";
    try {
      const r = await fetch("/api/v1/render", { method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body) });
      if (r.status === 503) return answered({ type: "busy", seq: v.seq, retry_after: Number(r.headers.get("Retry-After") || 1) });
      if (!r.ok) { const j = await r.json().catch(() => ({ detail: r.statusText })); return answered(Object.assign({ type: "error", status: r.status }, j)); }
      Object.assign(meta, { render_ms: Number(r.headers.get("X-Render-Ms")), stages: r.headers.get("X-Stages") || "", format: "png" });
      if (r.headers.get("X-Quality")) meta.setting = r.headers.get("X-Quality");
      const blob = await r.blob();
      meta.bytes = blob.size;
      show(meta, blob);
      answered(meta);
    } catch (e) { answered({ type: "failed", seq: v.seq, detail: String(e) }); }
  }

  // ---- showing a frame: never one older than the one shown ----
  function show(m, blob) {
    state.arrived.push(m.seq);  // every frame that came, shown or not (the tests check the order)
    if (m.seq <= state.shown) return;
    state.shown = m.seq;
    state.frames.push({ seq: m.seq, quality: m.quality, setting: m.setting, render_ms: m.render_ms, transport: ws ? "websocket" : "http" });
    const old = img.src;
    img.src = URL.createObjectURL(blob);
    if (old) setTimeout(() => URL.revokeObjectURL(old), 1000);
    if (m.seq > state.errorSeq) errorBox.hidden = true;  // an invalid view's error stays until a newer frame
    timing.textContent = `render ${Number(m.render_ms || 0).toFixed(1)} ms · ${m.bytes} bytes ${String(m.format || "png").toUpperCase()}` +
      (m.native ? ` · native ${m.native[0]}x${m.native[1]}` : "") + ` · ${ws ? "stream" : "HTTP"}` +
      (m.dropped !== undefined ? ` · ${m.dropped} of ${m.received} views dropped as superseded` : "");
    quality.textContent = `${m.quality} · ${m.setting}`;
    quality.dataset.quality = m.quality;
    stages.replaceChildren(...(m.stages || "").split(", ").filter(Boolean).map((s) => {
      const [name, status] = s.split("="), li = document.createElement("li");
      li.className = status; li.textContent = name + " " + status; return li;
    }));
    document.getElementById("url").textContent = F.url();
    document.getElementById("cli").textContent = F.cli();
  }

  // ---- requests: drafts while moving, the full frame REFINE_MS after the last move ----
  let refineTimer = null, rafPending = false;
  function moved() {
    writeUrl();
    if (!rafPending) { rafPending = true; requestAnimationFrame(() => { rafPending = false; submit(view(true)); }); }
    clearTimeout(refineTimer);
    refineTimer = setTimeout(full, REFINE_MS);
  }
  function full() { clearTimeout(refineTimer); writeUrl(); submit(view(false)); }
  state.full = full;

  // mouse + touch (pointer events), pinch with two pointers
  const pointers = new Map();
  let pinch = 0;
  frame.addEventListener("pointerdown", (e) => { frame.setPointerCapture(e.pointerId); pointers.set(e.pointerId, [e.clientX, e.clientY]); e.preventDefault(); });
  frame.addEventListener("pointermove", (e) => {
    const p = pointers.get(e.pointerId);
    if (!p) return;
    if (pointers.size === 2) {
      pointers.set(e.pointerId, [e.clientX, e.clientY]);
      const [a, b] = [...pointers.values()], d = Math.hypot(a[0] - b[0], a[1] - b[1]);
      if (pinch) zoomBy(d / pinch);
      pinch = d;
      return moved();
    }
    turn(e.clientX - p[0], e.clientY - p[1]);
    pointers.set(e.pointerId, [e.clientX, e.clientY]);
    moved();
  });
  const up = (e) => { pointers.delete(e.pointerId); pinch = 0; };
  frame.addEventListener("pointerup", up);
  frame.addEventListener("pointercancel", up);
  frame.addEventListener("wheel", (e) => { e.preventDefault(); zoomBy(Math.exp(-e.deltaY * 0.002)); moved(); }, { passive: false });
  frame.addEventListener("dblclick", () => {
    for (const n of ["rx", "ry", "rz", "zoom"]) field(n).value = field(n).dataset.default;
    full();
  });
  frame.tabIndex = 0;
  frame.addEventListener("keydown", (e) => {
    const px = KEY_STEP_DEG / DEG_PER_PX;
    const step = { ArrowLeft: [-px, 0], ArrowRight: [px, 0], ArrowUp: [0, -px], ArrowDown: [0, px] }[e.key];
    if (!step) return;
    e.preventDefault();
    turn(step[0], step[1]);
    full();
  });

  // the form and the toolbar are live
  form.addEventListener("submit", (e) => { e.preventDefault(); full(); });
  form.addEventListener("change", full);
  opacity.addEventListener("input", moved);
  encoding.addEventListener("change", full);
  function windowFields() {
    if (wlOn.checked) { field("window_center").value = wlCenter.value; field("window_width").value = wlWidth.value; }
    else { field("window_center").value = ""; field("window_width").value = ""; }
  }
  wlOn.addEventListener("change", () => { windowFields(); full(); });
  for (const s of [wlCenter, wlWidth]) s.addEventListener("input", () => { if (wlOn.checked) { windowFields(); moved(); } });
  function placeWindow() {
    const vol = state.volumes[field("volume").value];
    if (!vol) return;
    const [lo, hi] = vol.value_range, span = hi - lo || 1;
    wlCenter.min = lo; wlCenter.max = hi; wlCenter.step = span / 500;
    wlWidth.min = span / 500; wlWidth.max = span; wlWidth.step = span / 500;
    wlCenter.value = field("window_center").value || (lo + hi) / 2;
    wlWidth.value = field("window_width").value || span / 2;
  }
  field("volume").addEventListener("change", placeWindow);

  async function start() {
    readUrl();
    try {
      const r = await fetch("/api/v1/volumes");
      if (r.ok) for (const v of (await r.json()).volumes) state.volumes[v.name] = v;
    } catch (e) { /* the form still works; opacity scale needs the presets */ }
    placeWindow();
    await connect();
    full();
  }
  start();
})();
