// PermWeb turntable: GET /api/v1/turntable with the form's view and scene, progress from
// /api/v1/turntable/progress/{job} while it renders, then a preview and a download link.
(function () {
  const F = window.permwebForm;
  const button = document.getElementById("tt-button");
  const bar = document.getElementById("tt-progress");
  const note = document.getElementById("tt-note");
  const link = document.getElementById("tt-download");
  const preview = document.getElementById("tt-preview");

  function uuid4() {  // crypto.randomUUID needs a secure context; getRandomValues does not
    if (crypto.randomUUID) return crypto.randomUUID();
    const b = crypto.getRandomValues(new Uint8Array(16));
    b[6] = (b[6] & 0x0f) | 0x40; b[8] = (b[8] & 0x3f) | 0x80;
    const h = Array.from(b, (x) => x.toString(16).padStart(2, "0")).join("");
    return `${h.slice(0, 8)}-${h.slice(8, 12)}-${h.slice(12, 16)}-${h.slice(16, 20)}-${h.slice(20)}`;
  }

  button.addEventListener("click", async () => {
    const q = F.params();
    if (q.has("window_center") && q.has("window_width")) q.delete("tf");
    q.delete("format");
    const frames = Number(document.getElementById("tt-frames").value);
    const job = uuid4();  // unique across clients: the server refuses an id that is running
    q.set("frames", frames);
    q.set("axis", document.getElementById("tt-axis").value);
    q.set("job", job);
    button.disabled = true;
    link.hidden = true;
    bar.hidden = false; bar.max = frames; bar.value = 0;
    note.textContent = `rendering ${frames} frames...`;
    const poll = setInterval(async () => {
      const r = await fetch("/api/v1/turntable/progress/" + job).catch(() => null);
      if (r && r.ok) { const p = await r.json(); bar.value = p.done; note.textContent = `${p.done} of ${p.frames} frames`; }
    }, 250);
    try {
      const r = await fetch("/api/v1/turntable?" + q.toString());
      if (!r.ok) {
        const j = await r.json().catch(() => ({ detail: r.statusText }));
        throw new Error(r.status + ": " + (r.status === 503 ? "busy, retry later" : (typeof j.detail === "string" ? j.detail : JSON.stringify(j.detail))));
      }
      const blob = await r.blob();
      if (link.href) URL.revokeObjectURL(link.href);
      link.href = URL.createObjectURL(blob);
      link.download = `turntable-${q.get("volume")}-${q.get("axis")}-${frames}.gif`;
      link.textContent = `download GIF (${frames} frames, ${(blob.size / 1024).toFixed(0)} KiB)`;
      link.hidden = false;
      preview.src = link.href;
      bar.value = frames;
      note.textContent = `${frames} frames in ${Number(r.headers.get("X-Render-S")).toFixed(1)} s on ${r.headers.get("X-Workers")} worker(s)`;
    } catch (e) {
      note.textContent = "turntable failed: " + e.message;
    } finally {
      clearInterval(poll);
      button.disabled = false;
    }
  });
})();
