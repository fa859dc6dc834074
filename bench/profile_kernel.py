"""Where the warp kernel's cycles go: ``perf`` samples of its machine code, instruction by instruction.

    python bench/profile_kernel.py [--scene head_pre] [--seconds 6] [--threads 1] [--top 40]

numba's machine code has no symbols, so ``perf record`` (the software clock event: this VM
has no hardware counters) samples the process while one thread renders the scene over and
over; the samples that fall in anonymous executable memory are the JIT code.  The hot range
(0.1 to 99.9 % of those samples) is read from this process's memory and disassembled with
``objdump``, and each instruction gets its share of the samples.  Two caveats when reading it:
a sample lands on the instruction *after* the one that stalled (skid), and a long latency chain
shows up on the compare or branch that waits for it.

Writes ``<out>/annot.<scene>.txt`` (the whole disassembly, share in % before each line) and
prints the top instructions and the samples outside the JIT code (numpy, Python).  Needs
``perf`` and ``objdump`` (Debian's linux-perf and binutils) and permission to profile.
"""

from __future__ import annotations

import argparse
import collections
import ctypes
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

USER_SPACE = 1 << 47


def scene_params(name: str):
    """(Volume, RenderParams) of a named scene: head_* the built-in head, sl_* the 256^3
    phantom, sl128_* the 128^3 one, ct_* the 512 x 512 x 250 synthetic CT (the peer
    benchmark's views and TFs)."""
    from renderer.pipeline import RenderParams

    kinds = {"pre": {}, "pre_shaded": {"shading": True}, "post_shaded": {"shading": True, "classification": "post"},
             "mip": {"mode": "mip"}}
    vol, _, kind = name.partition("_")
    kw = dict(kinds[kind])
    if vol == "head":
        from server.volumes import builtin_head

        if "mode" not in kw:
            kw.update(tf="mri_head", ert=0.95)
        return builtin_head(), RenderParams(rx=90, ry=20, **kw)
    from bench.peers.scenes import ramp_tf, volume

    if "mode" not in kw:
        kw.update(tf=ramp_tf(), ert=0.95)
    name = {"sl128": "shepp_logan128", "ct": "ct512"}.get(vol, "shepp_logan256")
    return volume(name), RenderParams(rx=30, ry=20, rz=10, **kw)


SCENES = [f"{v}_{k}" for v in ("head", "sl", "sl128", "ct") for k in ("pre", "pre_shaded", "post_shaded", "mip")]


def jit_samples(perf_data: Path) -> tuple[collections.Counter, collections.Counter]:
    """(samples per instruction address in JIT code, samples per symbol elsewhere)."""
    out = subprocess.run(["perf", "script", "-i", str(perf_data), "-F", "ip,sym,dso"], capture_output=True, text=True,
                         check=True).stdout
    jit, other = collections.Counter(), collections.Counter()
    for line in out.splitlines():
        parts = line.split()
        if not parts:
            continue
        ip, where = int(parts[0], 16), " ".join(parts[1:])
        if ip < USER_SPACE and "[unknown]" in where:
            jit[ip] += 1
        else:
            other[where] += 1
    return jit, other


def _mapping(addr: int) -> tuple[int, int]:
    """[start, end) of this process's memory mapping that holds ``addr`` (/proc/self/maps)."""
    with open("/proc/self/maps") as f:
        for line in f:
            start, end = (int(x, 16) for x in line.split()[0].split("-"))
            if start <= addr < end:
                return start, end
    raise ValueError(f"{addr:#x} is not mapped")


def annotate(jit: collections.Counter, out: Path, scene: str, top: int) -> None:
    start, end = _mapping(jit.most_common(1)[0][0])  # the hottest code's mapping; others dropped
    jit = collections.Counter({a: n for a, n in jit.items() if start <= a < end})
    ordered = sorted(jit.elements())
    lo, hi = ordered[len(ordered) // 1000], ordered[-len(ordered) // 1000 - 1]
    base = max(start, lo - 256)
    code = out / f"code.{scene}.bin"
    code.write_bytes(ctypes.string_at(base, min(end, hi + 256) - base))  # this process's own JIT code
    dis = subprocess.run(["objdump", "-D", "-b", "binary", "-m", "i386:x86-64", f"--adjust-vma={base:#x}", str(code)],
                         capture_output=True, text=True, check=True).stdout
    total = sum(jit.values())
    rows = []
    for line in dis.splitlines():
        head = line.strip().split(":")[0]
        try:
            rows.append((int(head, 16), line))
        except ValueError:
            continue
    with open(out / f"annot.{scene}.txt", "w") as f:
        for addr, line in rows:
            f.write(f"{100 * jit.get(addr, 0) / total:6.2f} {line}\n")
    print(f"\nhot range {lo:#x}..{hi:#x} ({hi - lo} bytes); top instructions, % of the JIT samples:")
    for c, line in sorted(((jit.get(a, 0), line) for a, line in rows), reverse=True)[:top]:
        print(f"{100 * c / total:6.2f} {line.strip()}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scene", default="head_pre", choices=SCENES)
    ap.add_argument("--seconds", type=float, default=6.0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--top", type=int, default=40)
    ap.add_argument("--out", type=Path, default=Path(tempfile.gettempdir()) / "permweb-profile")
    ns = ap.parse_args(argv)
    import os

    import numba

    from bench.machine import describe
    from renderer.pipeline import render

    ns.out.mkdir(parents=True, exist_ok=True)
    print(f"# {describe()}")
    numba.set_num_threads(ns.threads)
    vol, params = scene_params(ns.scene)
    for _ in range(3):  # compiled and warm
        res = render(vol, params)
    print(f"# {ns.scene}: {res.samples} samples, {res.visited} screen voxels visited per frame")
    stop = threading.Event()
    frames = [0]

    def loop():
        while not stop.is_set():
            render(vol, params)
            frames[0] += 1

    t = threading.Thread(target=loop)
    t.start()
    time.sleep(0.5)
    data = ns.out / f"perf.{ns.scene}.data"
    try:
        subprocess.run(["perf", "record", "-q", "-e", "cpu-clock", "-F", "5000", "-p", str(os.getpid()), "-o", str(data),
                        "--", "sleep", str(ns.seconds)], check=True)
    finally:
        stop.set()
        t.join()
    jit, other = jit_samples(data)
    total = sum(jit.values()) + sum(other.values())
    print(f"# {frames[0]} frames; {total} samples, {100 * sum(jit.values()) / total:.1f} % in JIT code; elsewhere:")
    for where, c in other.most_common(8):
        print(f"{100 * c / total:6.2f} {where}")
    annotate(jit, ns.out, ns.scene, ns.top)
    print(f"\n# whole annotated disassembly: {ns.out / f'annot.{ns.scene}.txt'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
