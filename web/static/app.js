// PermWeb form: render inline, show render time, stages, and the equivalent API URL / CLI.
(function () {
  const form = document.getElementById("render-form");
  const button = document.getElementById("render-button");
  const img = document.getElementById("image");
  const timing = document.getElementById("timing");
  const stages = document.getElementById("stages");
  const errorBox = document.getElementById("error");
  form.removeAttribute("target");

  function params() {
    const q = new URLSearchParams();
    for (const el of form.elements) {
      if (!el.name) continue;
      if (el.type === "checkbox") q.set(el.name, el.checked ? "true" : "false");
      else if (el.value !== "") q.set(el.name, el.value);
    }
    return q;
  }

  // service-only fields: the command line renders in-process, without the quality knob
  const NOT_CLI = new Set(["format", "quality", "budget_ms"]);

  function cli(q) {
    const parts = ["permweb render"];
    for (const el of form.elements) {
      if (!el.name || NOT_CLI.has(el.name)) continue;
      const flag = "--" + el.name.replace(/_/g, "-");
      if (el.type === "checkbox") {
        if (String(el.checked) !== el.dataset.default) parts.push(el.checked ? flag : "--no-" + el.name.replace(/_/g, "-"));
      } else if (el.value !== "" && el.value !== el.dataset.default && Number(el.value) !== Number(el.dataset.default)) {
        parts.push(flag + " " + el.value);
      }
    }
    parts.push("-o image." + q.get("format"));
    return parts.join(" ");
  }

  async function render(ev) {
    if (ev) ev.preventDefault();
    const q = params();
    const url = "/api/v1/render?" + q.toString();
    button.disabled = true;
    errorBox.hidden = true;
    timing.textContent = "Rendering...";
    const t0 = performance.now();
    try {
      const r = await fetch(url);
      if (!r.ok) {
        const body = await r.json().catch(() => ({ detail: r.statusText }));
        throw new Error(r.status + ": " + (body.message || (typeof body.detail === "string" ? body.detail : JSON.stringify(body.detail, null, 2))));
      }
      const blob = await r.blob();
      if (img.src) URL.revokeObjectURL(img.src);
      img.src = URL.createObjectURL(blob);
      const wall = performance.now() - t0;
      timing.textContent = `render ${Number(r.headers.get("X-Render-Ms")).toFixed(1)} ms` +
        ` · encode ${Number(r.headers.get("X-Encode-Ms")).toFixed(1)} ms` +
        ` · round trip ${wall.toFixed(0)} ms · ${r.headers.get("X-Workers")} worker(s)` +
        ` · ${q.get("format").toUpperCase()} ${blob.size} bytes · native ${r.headers.get("X-Native-Size")}` +
        (r.headers.get("X-Quality") ? ` · quality ${r.headers.get("X-Quality")}` +
          ` (predicted ${Number(r.headers.get("X-Quality-Predicted-Ms")).toFixed(1)} ms)` : "");
      stages.replaceChildren(...(r.headers.get("X-Stages") || "").split(", ").filter(Boolean).map((s) => {
        const [name, status] = s.split("=");
        const li = document.createElement("li");
        li.className = status;
        li.textContent = name + " " + status;
        return li;
      }));
      document.getElementById("url").textContent = url;
      document.getElementById("cli").textContent = cli(q);
    } catch (e) {
      timing.textContent = "Render failed.";
      errorBox.textContent = e.message;
      errorBox.hidden = false;
    } finally {
      button.disabled = false;
    }
  }
  form.addEventListener("submit", render);
})();
