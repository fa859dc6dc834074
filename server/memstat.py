"""Memory of a process tree from /proc/PID/smaps_rollup (Linux).

RSS counts every resident page a process maps, so N workers mapping one shared volume
count it N times; PSS (proportional set size) divides each shared page by the number of
processes mapping it, so the PSS of all processes together is the real footprint.  The
shared-memory volume blocks show up as ``Shmem`` / file-backed pages under /dev/shm.
"""

from __future__ import annotations

FIELDS = ("Rss", "Pss", "Shared_Clean", "Shared_Dirty", "Private_Clean", "Private_Dirty", "Pss_Shmem")


def rollup(pid: int) -> dict[str, int] | None:
    """Selected smaps_rollup fields in bytes, or None if the process is gone / not readable."""
    try:
        with open(f"/proc/{pid}/smaps_rollup") as f:
            lines = f.read().splitlines()
    except OSError:
        return None
    out: dict[str, int] = {}
    for line in lines[1:]:
        key, _, rest = line.partition(":")
        if key in FIELDS:
            out[key.lower()] = int(rest.split()[0]) * 1024
    return out


def shm_mapping_rss(pid: int, marker: str = "/dev/shm/") -> int:
    """Resident bytes of this process's mappings of shared-memory blocks (from smaps)."""
    total = 0
    try:
        with open(f"/proc/{pid}/smaps") as f:
            in_shm = False
            for line in f:
                first = line.split(None, 1)[0]
                if "-" in first and len(line.split()) >= 5:  # a mapping header line
                    in_shm = marker in line
                elif in_shm and first == "Rss:":
                    total += int(line.split()[1]) * 1024
    except OSError:
        return 0
    return total


def tree(pids: dict[str, int]) -> dict:
    """Per-process rollups and totals for {label: pid}."""
    procs = {}
    tot = {"rss": 0, "pss": 0}
    for label, pid in pids.items():
        r = rollup(pid)
        if r is None:
            continue
        r["pid"] = pid
        r["shm_rss"] = shm_mapping_rss(pid)
        procs[label] = r
        tot["rss"] += r.get("rss", 0)
        tot["pss"] += r.get("pss", 0)
    return {"processes": procs, "total_rss": tot["rss"], "total_pss": tot["pss"]}
