"""``rsv ablation`` on a Ray cluster started the way Ray's users start one, and the one-line
errors of a missing or refused token.

The cluster tests run one shell script in a private network and process namespace
(:func:`cluster`): it writes a token where Ray keeps it (``ray get-auth-token --generate`` into
a temporary HOME's ``~/.ray/auth_token``), starts a head with Ray's defaults (``ray start
--head``: Ray turns token authentication on because a token exists), runs ``rsv ablation``
against it with a wrong and with no token, attaches a worker node (``RAY_AUTH_MODE=token ray
start --address``, which Ray needs on a worker), runs the ablation through both nodes and
stops Ray there; the kernel ends whatever is left with the namespace. The same ablation on the
local pool is the reference: every result equal (:func:`comparable`), every mask byte-equal.

Short on purpose: 2 placements x right lobe x both corrections on normal_small, each scan cut
at 10 s of simulated time (part of the lobe, a mask of about 0.6 ml): what is compared is the
executors, not the accuracy.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from rsv_drake.apps.studies import ray_cluster as rc
from rsv_drake.apps.studies.ablation import AblationOptions, ablation_jobs
from rsv_drake.apps.studies.jobs import ResultStore, comparable, job_id
from rsv_drake.apps.two_process import in_namespace_command
from rsv_drake.cli import main
from rsv_drake.errors import RsvError

ROOT = Path(__file__).resolve().parents[3]
RAY = Path(sys.executable).parent / "ray"
ADDRESS = "127.0.0.1:6390"
ABLATION = [
    "ablation",
    "--placements", "2",
    "--segmenter", "oracle",
    "--phantom", "normal_small",
    "--corrections", "both",
    "--lobes", "right",
    "--max-sim-time", "10",
    "--no-progress",
]  # fmt: skip


def _options(out: Path) -> AblationOptions:
    """The jobs that ABLATION runs (for their ids)."""
    return AblationOptions(
        out_dir=out,
        placements=2,
        segmenter="oracle",
        phantom="normal_small",
        settings=("both",),
        lobes=("right",),
        max_sim_time_s=10.0,
    )


def _why_no_cluster() -> str | None:
    try:
        import ray  # noqa: F401
    except ImportError:
        return "Ray is in the test extra: pip install -e '.[test]'"
    if not RAY.exists():
        return f"the ray command is not beside this Python ({RAY})"
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        return "unshare or ip is not installed"
    r = subprocess.run(
        in_namespace_command("true", own_processes=True), capture_output=True, text=True
    )
    if r.returncode != 0:
        return f"unshare -n -p failed: {r.stderr.strip()[:120]}"
    return None


@pytest.fixture
def fresh_token_loader():
    """Ray caches what its token loader found in this process: start and end with a fresh one."""
    ray_raylet = pytest.importorskip("ray._raylet", reason="Ray is in the test extra")
    ray_raylet.AuthenticationTokenLoader.instance().reset_cache()
    yield
    ray_raylet.AuthenticationTokenLoader.instance().reset_cache()


def test_token_source_follows_rays_order(monkeypatch, tmp_path):
    monkeypatch.setenv("HOME", str(tmp_path))
    for name in ("RAY_AUTH_TOKEN", "RAY_AUTH_TOKEN_PATH"):
        monkeypatch.delenv(name, raising=False)
    assert rc.token_source() == str(tmp_path / ".ray" / "auth_token")
    monkeypatch.setenv("RAY_AUTH_TOKEN_PATH", "/secrets/ray-token")
    assert rc.token_source() == "RAY_AUTH_TOKEN_PATH=/secrets/ray-token"
    monkeypatch.setenv("RAY_AUTH_TOKEN", "abc")  # read before any file
    assert rc.token_source().startswith("RAY_AUTH_TOKEN ")
    fix = rc.where_to_put_token()
    assert str(tmp_path / ".ray" / "auth_token") in fix and "RAY_AUTH_TOKEN_PATH" in fix


def test_token_availability_and_a_bad_token_path(monkeypatch, tmp_path, fresh_token_loader):
    monkeypatch.setenv("HOME", str(tmp_path))
    for name in ("RAY_AUTH_TOKEN", "RAY_AUTH_TOKEN_PATH", "RAY_AUTH_MODE"):
        monkeypatch.delenv(name, raising=False)
    assert not rc.token_available()
    (tmp_path / ".ray").mkdir()
    (tmp_path / ".ray" / "auth_token").write_text("0123456789abcdef")
    assert rc.token_available()
    monkeypatch.setenv("RAY_AUTH_TOKEN_PATH", str(tmp_path / "missing"))
    with pytest.raises(RsvError, match="RAY_AUTH_TOKEN_PATH=.*missing names no readable token"):
        rc.token_available()  # Ray refuses it rather than fall back to ~/.ray/auth_token


def test_authentication_follows_what_the_cluster_asks(monkeypatch):
    """The decisions of prepare_authentication, with the cluster's answers made up."""
    answers: list[str] = []
    switched = []
    monkeypatch.setattr(rc, "_ask_gcs", lambda address, timeout_s: answers.pop(0))
    monkeypatch.setattr(rc, "_use_token_mode", lambda: switched.append(True))
    monkeypatch.setattr(rc, "token_available", lambda: True)
    for name in ("RAY_AUTH_MODE", "RAY_AUTH_TOKEN", "RAY_AUTH_TOKEN_PATH"):
        monkeypatch.delenv(name, raising=False)

    answers[:] = ["ok"]  # no authentication: none sent
    assert rc.prepare_authentication("h:1") == "disabled" and not switched
    answers[:] = ["unauthenticated", "ok"]  # a token required and ours accepted
    assert rc.prepare_authentication("h:1") == "token" and switched == [True]
    answers[:] = ["unauthenticated", "unauthenticated"]
    with pytest.raises(RsvError, match="refused the token from .*auth_token, not the token"):
        rc.prepare_authentication("h:1")
    answers[:] = ["unanswered: Timed out while waiting for GCS to become available."]
    with pytest.raises(RsvError, match=r"no Ray cluster answers at h:1 \(Timed out"):
        rc.prepare_authentication("h:1")
    monkeypatch.setattr(rc, "token_available", lambda: False)
    answers[:] = ["unauthenticated"]
    with pytest.raises(RsvError, match="requires token authentication and this machine has no"):
        rc.prepare_authentication("h:1")

    monkeypatch.setenv("RAY_AUTH_MODE", "Disabled")  # honoured, in any case, as Ray does
    answers[:] = ["unauthenticated"]
    with pytest.raises(RsvError, match="RAY_AUTH_MODE=Disabled here: unset RAY_AUTH_MODE"):
        rc.prepare_authentication("h:1")
    monkeypatch.setenv("RAY_AUTH_MODE", "token")
    answers[:] = []  # no token: refused before asking (Ray would abort the process)
    with pytest.raises(RsvError, match="RAY_AUTH_MODE=token but this machine has no Ray token"):
        rc.prepare_authentication("h:1")
    monkeypatch.setattr(rc, "token_available", lambda: True)
    monkeypatch.setenv("RAY_AUTH_TOKEN", "abc")
    answers[:] = ["unauthenticated"]
    with pytest.raises(RsvError, match="refused the token from RAY_AUTH_TOKEN "):
        rc.prepare_authentication("h:1")
    answers[:] = ["ok"]  # a cluster without authentication takes a token too
    assert rc.prepare_authentication("h:1") == "token"


def test_help_says_how_to_run_on_a_cluster(capsys):
    for command in ("ablation", "study"):
        with pytest.raises(SystemExit) as exit_:
            main([command, "--help"])
        assert exit_.value.code == 0
        text = capsys.readouterr().out
        assert "ray start --head" in text and "RAY_AUTH_MODE=token ray start --address" in text
        assert f"rsv {command} --executor ray --address HEAD:6379" in text
        assert "RAY_AUTH_TOKEN_PATH" in text and "~/.ray/auth_token" in text


def test_address_forms():
    assert rc.split_address("head:6379") == ("head", 6379)
    assert rc.split_address("ray://10.0.0.1:10001") == ("10.0.0.1", 10001)
    assert rc.split_address("[::1]:6379") == ("::1", 6379)
    for bad in ("head", "head:port", ":6379"):
        with pytest.raises(RsvError, match="not a Ray address"):
            rc.split_address(bad)


# -- a cluster in a namespace ------------------------------------------------------------------

CLUSTER_SCRIPT = """
set -u
step() {{
    name=$1; shift; t0=$(date +%s)
    "$@" >"$OUT/$name.out" 2>"$OUT/$name.err"; echo $? >"$OUT/$name.rc"
    echo "$name $(( $(date +%s) - t0 )) s" >>"$OUT/steps.log"
}}
step token {ray} get-auth-token --generate
step head {ray} start --head --node-ip-address=127.0.0.1 --port=6390 --num-cpus=1 \\
    --include-dashboard=false --temp-dir="$RAY_TMP"
step auto_wrong env RAY_AUTH_TOKEN=not-the-clusters-token {rsv} {ablation} --executor ray \\
    --address auto --out "$OUT/wrong"
step missing env HOME="$OUT/home-without-token" {rsv} {ablation} --executor ray \\
    --address {address} --out "$OUT/missing"
step worker env RAY_AUTH_MODE=token {ray} start --address={address} --num-cpus=1
step cluster {rsv} {ablation} --executor ray --address {address} --out "$OUT/cluster"
{ray} stop >"$OUT/stop.out" 2>&1
"""


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """Run CLUSTER_SCRIPT and the local reference; returns (out, reference store dir)."""
    reason = _why_no_cluster()
    if reason:
        pytest.skip(f"needs Ray and a private network and process namespace: {reason}")
    import matplotlib

    out = tmp_path_factory.mktemp("ray-cluster")
    (out / "home").mkdir()
    (out / "home-without-token").mkdir()
    # Ray's sockets live under its temp dir: keep the path short (AF_UNIX allows 107 bytes)
    ray_tmp = tempfile.mkdtemp(prefix="rsv-ray-", dir="/tmp")
    script = CLUSTER_SCRIPT.format(
        ray=RAY,
        rsv=f"{sys.executable} -m rsv_drake.cli",
        ablation=" ".join(ABLATION),
        address=ADDRESS,
    )
    env = {
        "PATH": "/usr/bin:/bin",
        "HOME": str(out / "home"),  # the token lives in this HOME's .ray/auth_token
        "OUT": str(out),
        "RAY_TMP": ray_tmp,
        # the nodes' workers import this checkout, with the same caches
        "PYTHONPATH": str(ROOT),
        "MPLCONFIGDIR": matplotlib.get_configdir(),
        "RAY_USAGE_STATS_ENABLED": "0",
    }
    for name in ("RSV_CACHE_DIR", "NUMBA_CACHE_DIR", "TMPDIR"):
        if name in os.environ:
            env[name] = os.environ[name]
    try:
        r = subprocess.run(
            in_namespace_command(script, own_processes=True),
            env=env,
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=480,
        )
    finally:
        shutil.rmtree(ray_tmp, ignore_errors=True)
    assert r.returncode == 0, r.stdout[-1000:] + r.stderr[-2000:]
    for step in ("token", "head", "worker"):
        assert _rc(out, step) == 0, _text(out, step, "err")[-2000:]
    reference = out / "local"
    assert main([*ABLATION, "--executor", "local", "--workers", "2", "--out", str(reference)]) == 0
    return out, reference


def _rc(out: Path, step: str) -> int:
    return int((out / f"{step}.rc").read_text())


def _text(out: Path, step: str, stream: str) -> str:
    return (out / f"{step}.{stream}").read_text()


@pytest.mark.slow
def test_ray_start_defaults_turn_token_authentication_on(cluster):
    out, _ = cluster
    head = _text(out, "head", "out") + _text(out, "head", "err")
    assert "Token authentication is enabled for this Ray cluster" in head
    assert (out / "home" / ".ray" / "auth_token").stat().st_size > 0


@pytest.mark.slow
def test_two_nodes_give_the_local_pools_results(cluster):
    out, reference = cluster
    assert _rc(out, "cluster") == 0, _text(out, "cluster", "err")[-3000:]
    printed = _text(out, "cluster", "out")
    assert f"Ray cluster at {ADDRESS}, 2 nodes, 2 CPUs, token authentication" in printed
    scans, unions = ablation_jobs(_options(reference))
    assert len(scans) == 2 and unions == []
    local, ray = ResultStore(reference), ResultStore(out / "cluster")
    nodes = set()
    for job in scans:
        a, b = local.result(job_id(job)), ray.result(job_id(job))
        assert a["status"] == "ok" and a["frames"] > 0, a
        assert comparable(a) == comparable(b)
        assert (
            local.file(job_id(job), "mask.nrrd").read_bytes()
            == ray.file(job_id(job), "mask.nrrd").read_bytes()
        )
        nodes.add(b["timing"]["ray_node"])
    assert len(nodes) == 2  # one CPU per node, both scans at once: one on each node
    data = json.loads((out / "cluster" / "ablation.json").read_text())
    assert data["run"]["cluster"] == {
        "address": ADDRESS,
        "nodes": 2,
        "cpus": 2,
        "authentication": "token",
    }
    assert data["summary"] == json.loads((reference / "ablation.json").read_text())["summary"]


def _one_line(out: Path, step: str, store: str) -> str:
    """The step's error output: exactly one line (no traceback, no Ray log lines), and no scan
    stored in its ``--out``."""
    assert _rc(out, step) == 2, _text(out, step, "err")[-2000:]
    lines = [line for line in _text(out, step, "err").splitlines() if line.strip()]
    assert len(lines) == 1, lines
    assert not list((out / store).glob("scans/*.json"))
    return lines[0]


@pytest.mark.slow
def test_wrong_token_is_one_line_naming_where_it_came_from(cluster):
    out, _ = cluster
    # --address auto: Ray resolves it to the one cluster in the namespace
    line = _one_line(out, "auto_wrong", "wrong")
    assert f"the Ray cluster at {ADDRESS} refused the token from RAY_AUTH_TOKEN" in line
    assert "ray get-auth-token" in line


@pytest.mark.slow
def test_missing_token_is_one_line_naming_where_to_put_it(cluster):
    out, _ = cluster
    line = _one_line(out, "missing", "missing")
    assert f"the Ray cluster at {ADDRESS} requires token authentication" in line
    assert str(out / "home-without-token" / ".ray" / "auth_token") in line
    assert "RAY_AUTH_TOKEN" in line and "RAY_AUTH_TOKEN_PATH" in line
