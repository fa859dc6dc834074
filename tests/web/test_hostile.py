"""Hostile input against the real stack (issue 10): schemathesis over the OpenAPI schema
(every route, a fixed seed, a bounded number of cases: no 5xx, every answer as the schema
documents it), and hand-made names, sizes and numbers that must get a clear 4xx while
the server keeps serving its volumes.  No answer carries a traceback or an internal path."""

from __future__ import annotations

import math
from urllib.parse import quote

import httpx
import hypothesis
import pytest
from hypothesis import HealthCheck, settings

from server.testing import running_stack
from tests.conftest import importable, require

#: Cases per operation and generation mode (valid / invalid input): > 1000 cases in all.
CASES_PER_OPERATION = 100
# (uploads up to 8 MB: the 5000-file DICOM series is ~4.6 MB of multipart)
ENV = {"PERMWEB_MAX_UPLOAD_BYTES": "8000000", "PERMWEB_MAX_VOXELS": "40000", "PERMWEB_CALIBRATION_FRAMES": "1",
       "PERMWEB_CALIBRATION_ANGLES": "1", "PERMWEB_MAX_SIZE": "256"}


@pytest.fixture(scope="module")
def hostile_stack(tmp_path_factory, phantom_path):
    env = {**ENV, "PERMWEB_VOLUMES": phantom_path}  # the 32^3 phantom only: thousands of renders stay cheap
    with running_stack(tmp_path_factory.mktemp("hostile"), [phantom_path], workers=2, queue_length=32, extra_env=env) as s:
        yield s


def _clean(r: httpx.Response | object, internal: tuple[str, ...]) -> None:
    text = r.text if hasattr(r, "text") else ""
    assert "Traceback" not in text and not any(p in text for p in internal), text[:500]


def test_schemathesis_every_route_no_5xx_and_as_documented(hostile_stack):
    """Every operation of /openapi.json, CASES_PER_OPERATION generated cases each (hypothesis
    derandomized: a fixed seed), through schemathesis' own checks.  Driven with hypothesis
    directly (schemathesis' pytest plugin does not load under this pytest)."""
    require(importable("schemathesis"), "schemathesis", ".venv/bin/pip install -e '.[test]'")
    import schemathesis
    from hypothesis import given
    from schemathesis.specs.openapi import checks as oc

    rs, web = hostile_stack
    schema = schemathesis.openapi.from_url(web.url + "/openapi.json")
    checks = [schemathesis.checks.not_a_server_error, oc.status_code_conformance, oc.content_type_conformance,
              oc.response_schema_conformance]
    internal = (str(rs.data_root), "/work/", "site-packages")
    counts, failures = {}, []
    runs = [(result.ok(), mode) for result in schema.get_all_operations()
            for mode in (schemathesis.GenerationMode.POSITIVE, schemathesis.GenerationMode.NEGATIVE)]
    for op, mode in runs:
        label = f"{op.method.upper()} {op.path} {mode.value}"
        try:
            strategy = op.as_strategy(generation_mode=mode)
        except Exception:  # noqa: BLE001 - nothing to negate (an operation without parameters)
            continue
        counts[label] = 0
        case_label = [label]

        @settings(max_examples=CASES_PER_OPERATION, derandomize=True, deadline=None, database=None,
                  suppress_health_check=list(HealthCheck))
        @given(case=strategy)
        def run(case):
            counts[case_label[0]] += 1
            r = case.call_and_validate(checks=checks, timeout=120)
            _clean(r, internal)

        try:
            run()
        except hypothesis.errors.Unsatisfiable:  # no invalid input exists (no parameters, or a free string)
            del counts[label]
        except (Exception, BaseExceptionGroup) as e:  # noqa: BLE001 - collect every operation's failure, then report them all
            failures.append(f"{label}: {type(e).__name__}: {str(e)[:1500]}")
    print(f"schemathesis: {sum(counts.values())} cases over {len(counts)} operations: {counts}")
    assert not failures, "\n\n".join(failures)
    assert len({k.rsplit(" ", 1)[0] for k in counts}) >= 10 and sum(counts.values()) >= 1000


NAMES = ["../etc", "../../../../etc/passwd", "/etc/passwd", "a\x00b", "%2e%2e%2fetc", "..%2F..%2Fetc", "．．／etc",
         "ｅｔｃ", "a/b", "a\\b", ".hidden", "x" * 10_000, " ", "CON", "naïve"]


def test_names_everywhere_get_a_4xx_and_nothing_outside_the_root(hostile_stack):
    rs, web = hostile_stack
    internal = (str(rs.data_root), "/work/", "site-packages")
    for n in NAMES:
        for r in (httpx.get(web.url + "/api/v1/render", params={"volume": n}, timeout=60),
                  httpx.post(web.url + "/api/v1/render", json={"volume": n}, timeout=60),
                  httpx.post(web.url + "/api/v1/volumes", files=[("name", (None, n)), ("file", ("a.npy", b"\x93NUMPY"))],
                             timeout=60),
                  httpx.get(web.url + "/api/v1/volumes/" + quote(n, safe=""), timeout=60),
                  httpx.delete(web.url + "/api/v1/volumes/" + quote(n, safe=""), timeout=60),
                  httpx.get(web.url + "/api/v1/quality/" + quote(n, safe=""), timeout=60)):
            assert 400 <= r.status_code < 500, (n[:40], r.request.method, r.request.url, r.status_code, r.text[:300])
            _clean(r, internal)
    assert sorted(p.name for p in rs.data_root.iterdir() if not p.name.startswith(".")) == []
    assert httpx.get(web.url + "/api/v1/render", params={"volume": "ball32", "size": 32}, timeout=60).status_code == 200


@pytest.mark.parametrize("field", ["rx", "ry", "rz", "sampling", "ert", "ka", "kd", "ks", "shininess", "octree_threshold",
                                   "window_center", "window_width", "budget_ms", "size"])
def test_nan_inf_and_huge_numbers_get_a_422_naming_the_field(hostile_stack, field):
    rs, web = hostile_stack
    for v in ("nan", "inf", "-inf", "1e308", "-1e308", "1e999", "10" * 400):
        extra = {"window_width": 10} if field == "window_center" else {"window_center": 10} if field == "window_width" else {}
        extra.update({"quality": "auto"} if field == "budget_ms" else {})
        r = httpx.get(web.url + "/api/v1/render", params={"volume": "ball32", field: v, **extra}, timeout=60)
        if v in ("1e308", "-1e308") and r.status_code == 200:
            continue  # finite and inside the field's range (an angle, a budget, a window): a valid request
        if field == "window_center" and v in ("1e308", "-1e308"):  # (the window's width then vanishes)
            assert r.status_code == 422 and r.json()["detail"][0]["field"] == "window_width", r.text
            continue
        assert r.status_code == 422, (field, v, r.status_code, r.text[:300])
        assert field in {d.get("field") for d in r.json()["detail"]}, r.json()
    for v in (math.nan, math.inf, 1e308):
        r = httpx.post(web.url + "/api/v1/render", content=f'{{"volume": "ball32", "{field}": {v!r}}}'.replace("nan", "NaN")
                       .replace("inf", "Infinity"), headers={"Content-Type": "application/json"}, timeout=60)
        assert r.status_code == 422 or math.isfinite(v) and r.status_code == 200, (field, v, r.text[:300])
        assert "Traceback" not in r.text
    assert httpx.get(web.url + "/api/v1/render", params={"volume": "ball32", "size": 32}, timeout=60).status_code == 200


def _nii_gz(shape, dtype="uint8", trailing: int = 0, cut: int = 0) -> bytes:
    """A gzipped NIfTI header declaring ``shape``, optionally padded or cut.  uint8: a dtype
    whose kernels earlier tests have compiled into numba's cache (a new one makes every
    worker compile each kernel path, minutes on a loaded machine)."""
    import gzip
    import io

    import nibabel as nib
    import numpy as np

    img = nib.Nifti1Image(np.zeros((2, 2, 2), dtype), np.eye(4))
    img.header.set_data_shape(shape)
    raw = img.header.binaryblock + b"\0" * 4 + b"\0" * (trailing or 16)
    gz = gzip.compress(raw, 9)
    return gz[:-cut] if cut else gz


def test_bombs_and_truncated_files_get_a_4xx_and_the_volumes_stay(hostile_stack):
    rs, web = hostile_stack
    before = [v["name"] for v in httpx.get(web.url + "/api/v1/volumes", timeout=30).json()["volumes"]]
    cases = [
        ("bomb_header", _nii_gz((4096, 4096, 4096)), "exceeds the limit"),           # claims 64 Gi voxels
        ("trunc_gz", _nii_gz((16, 16, 16), trailing=8192 * 2)[:60], None),             # gzip cut inside the header
    ]
    for name, data, text in cases:
        r = httpx.post(web.url + "/api/v1/volumes", files=[("name", (None, name)), ("file", (f"{name}.nii.gz", data))],
                       timeout=120)
        assert 400 <= r.status_code < 500, (name, r.status_code, r.text[:300])
        msg = r.json().get("message") or r.json().get("detail")
        assert isinstance(msg, str) and msg and (text is None or text in msg), (name, msg)
        _clean(r, (str(rs.data_root), "/work/", "site-packages"))
    # 150 MB of zeros behind a valid 16^3 header, 150 kB gzipped: the reader inflates only the
    # declared voxels (8 kB), so it is just a valid volume with trailing bytes
    r = httpx.post(web.url + "/api/v1/volumes", files=[("name", (None, "bomb_zeros")),
                   ("file", ("z.nii.gz", _nii_gz((16, 16, 16), trailing=150_000_000)))], timeout=120)
    assert r.status_code == 201 and r.json()["volume"]["nbytes"] == 16**3, r.text[:300]
    assert httpx.delete(web.url + "/api/v1/volumes/bomb_zeros", timeout=60).status_code == 204
    r = httpx.get(web.url + "/api/v1/render", params={"volume": "ball32", "size": 4096}, timeout=60)
    assert r.status_code == 422 and r.json()["detail"][0]["field"] == "size"
    assert [v["name"] for v in httpx.get(web.url + "/api/v1/volumes", timeout=30).json()["volumes"]] == before
    r = httpx.get(web.url + "/api/v1/render", params={"volume": "ball32", "size": 32}, timeout=900)
    assert r.status_code == 200, (r.status_code, r.headers, r.text[:300])


def test_a_series_of_5000_tiny_dicom_files_gets_a_4xx_and_serving_goes_on(hostile_stack, tmp_path):
    """5000 files of 2 x 2 pixels (one series): refused with a message naming the size and the
    minimum, after the first file's header; the volumes stay and renders go on."""
    import numpy as np

    from server.readers.dicom import MIN_SLICE_SIDE
    from tests.server.readers.dicom_series import write_slice

    rs, web = hostile_stack
    before = [v["name"] for v in httpx.get(web.url + "/api/v1/volumes", timeout=30).json()["volumes"]]
    files = []
    for k in range(5000):  # pydicom for a few distinct slices; the rest are copies of their bytes
        if k < 4:
            write_slice(tmp_path / f"{k}.dcm", np.full((2, 2), k, np.uint16), ipp=(0.0, 0.0, float(k)),
                        iop=(1, 0, 0, 0, 1, 0), series_uid="1.2.3.5000")
        files.append(("file", (f"IM{k:05d}.dcm", (tmp_path / f"{k % 4}.dcm").read_bytes())))
    r = httpx.post(web.url + "/api/v1/volumes", files=[("name", (None, "tiny5000"))] + files, timeout=300)
    assert 400 <= r.status_code < 500, (r.status_code, r.text[:300])
    msg = r.json().get("message") or r.json().get("detail")
    assert isinstance(msg, str) and "2 x 2 pixels" in msg and f"at least {MIN_SLICE_SIDE} x {MIN_SLICE_SIDE}" in msg, msg
    _clean(r, (str(rs.data_root), "/work/", "site-packages"))
    assert [v["name"] for v in httpx.get(web.url + "/api/v1/volumes", timeout=30).json()["volumes"]] == before
    assert httpx.get(web.url + "/api/v1/render", params={"volume": "ball32", "size": 32}, timeout=300).status_code == 200
