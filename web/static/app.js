// PermWeb form helpers: the query of the form's fields, the equivalent API URL and CLI
// command. The viewer (viewer.js) renders; the turntable (turntable.js) animates.
(function () {
  const form = document.getElementById("render-form");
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

  function cli() {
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
    parts.push("-o image." + (form.elements.format ? form.elements.format.value : "png"));
    return parts.join(" ");
  }

  function url() {
    const q = params();
    if (q.has("window_center") && q.has("window_width")) q.delete("tf");
    return "/api/v1/render?" + q.toString();
  }

  window.permwebForm = { form, params, cli, url };
})();
