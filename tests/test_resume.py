"""Resume that is always right: a killed coordinator leaves no shard builder behind, one builder per
shard (concurrent builds, a dead Dask client's tasks), skipping only what the same plan built,
folders of another dataset refused, and coordination / environment errors as one-line errors.

Kill points are found in the shard journals (``OUT/.work/<shard>.journal``), never by sleeping.
"""

from __future__ import annotations

import errno
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import psutil
import pytest

from datagen.cli import main as cli
from datagen.shards.writer import marker_valid

TINY = """
[dataset]
name = "{name}"
seed = {seed}
[characters]
procedural = {{ count = 1, seed = 1 }}
[motions]
procedural = true
[splits.train]
characters = "rest"
motions = "rest"
max_sources = {max_sources}
[pairs]
targets_per_source = 1
source_frames = {{ mode = "stride", count = 1, stride = 10, start = 5 }}
[geometry]
n_points = {n_points}
n_anchors = 32
n_completion = 8
wrap = false
[shards]
pairs_per_shard = {per_shard}
"""
N_SHARDS = 4
DEADLINE = 120.0  # seconds any wait below may take before the test fails (never reached when healthy)


def tiny(path: Path, name="tiny", seed=3, n_points=256, per_shard=1, max_sources=N_SHARDS) -> Path:
    path.write_text(TINY.format(name=name, seed=seed, n_points=n_points, per_shard=per_shard, max_sources=max_sources))
    return path


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("datagen-cache")


@pytest.fixture(autouse=True)
def _cache(cache, monkeypatch):
    monkeypatch.setenv("DATAGEN_CACHE", str(cache))


@pytest.fixture(scope="module")
def ref(tmp_path_factory, cache):
    """An uninterrupted build of the tiny manifest: (manifest, folder)."""
    os.environ["DATAGEN_CACHE"] = str(cache)  # module scope: monkeypatch is per test
    d = tmp_path_factory.mktemp("ref")
    m = tiny(d / "tiny.toml")
    assert cli(["build", str(m), "--out", str(d / "out"), "--jobs", "2", "--quiet"]) == 0
    assert len(shard_bytes(d / "out")) == N_SHARDS
    return m, d / "out"


@pytest.fixture(scope="module")
def other(tmp_path_factory, cache):
    """A build of another dataset (another name and seed): (manifest, folder)."""
    os.environ["DATAGEN_CACHE"] = str(cache)
    d = tmp_path_factory.mktemp("other")
    m = tiny(d / "other.toml", name="other", seed=4)
    assert cli(["build", str(m), "--out", str(d / "out"), "--jobs", "2", "--quiet"]) == 0
    return m, d / "out"


def shard_bytes(out: Path) -> dict[str, bytes]:
    return {p.relative_to(out).as_posix(): p.read_bytes() for p in sorted(out.rglob("shard-*.parquet"))}


def shard_names(m: Path) -> list[str]:
    """The shards of manifest ``m``, in ``plan.shards`` order."""
    from datagen.manifest import load_manifest
    from datagen.plan import make_plan

    return [sh.name for sh in make_plan(load_manifest(m)).shards]


def work_name(shard: str, suffix: str) -> str:
    """The name of a shard's file in ``OUT/.work`` (``train/x.parquet`` -> ``train__x.parquet.journal``)."""
    return shard.replace("/", "__") + suffix


def copy_of(folder: Path, dst: Path) -> Path:
    shutil.copytree(folder, dst)
    return dst


def journals(out: Path) -> dict[str, list[str]]:
    return {p.name: p.read_text().splitlines() for p in sorted((out / ".work").glob("*.journal"))}


def builds_per_shard(out: Path) -> dict[str, int]:
    return {name: sum(line.startswith("build ") for line in lines) for name, lines in journals(out).items()}


def temps(out: Path) -> list[Path]:
    return [p for p in out.rglob("*") if ".tmp-" in p.name]


def start_build(m: Path, out: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "datagen.cli", "build", str(m), "--out", str(out), "--quiet", *extra],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)


def wait_for(cond, what: str, proc: subprocess.Popen | None = None) -> None:
    deadline = time.monotonic() + DEADLINE
    while not cond():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        assert proc is None or proc.poll() is None, f"the build ended before {what}"
        time.sleep(0.005)


def done_shards(out: Path) -> int:
    try:
        return sum(bool(lines) and lines[-1].startswith("done ") for lines in journals(out).values())
    except FileNotFoundError:
        return 0


def pair_started(out: Path) -> bool:
    try:
        return any(line.startswith("pair ") for lines in journals(out).values() for line in lines)
    except FileNotFoundError:
        return False


def strays(out: Path, ours: int) -> list[psutil.Process]:
    """Live processes that work on ``out`` and are not children of ``ours`` (the rerun)."""
    found = []
    for p in psutil.process_iter(["cmdline", "ppid", "status"]):
        if p.pid == ours or p.info["status"] == psutil.STATUS_ZOMBIE or p.info["ppid"] == ours:
            continue
        if any(str(out) in arg for arg in p.info["cmdline"] or ()):
            found.append(p)
    return found


def assert_none_alive_within(out: Path, seconds: float, also=()) -> None:
    deadline = time.monotonic() + seconds
    while True:
        alive = strays(out, os.getpid()) + [p for p in also if p.is_running() and p.status() != psutil.STATUS_ZOMBIE]
        if not alive:
            return
        assert time.monotonic() < deadline, f"still alive {seconds} s after the kill: {[p.cmdline() for p in alive]}"
        time.sleep(0.01)


# --- kill -9 of the coordinator, rerun at once ---------------------------------------------------

KILL_POINTS = {  # name -> condition on the folder, from its journals
    "0 complete": lambda out: pair_started(out),
    "1 complete": lambda out: done_shards(out) >= 1,
    "half complete": lambda out: done_shards(out) >= N_SHARDS // 2,
    "all but one complete": lambda out: done_shards(out) >= N_SHARDS - 1,
    "all complete": lambda out: done_shards(out) >= N_SHARDS,
}


@pytest.mark.parametrize("point", list(KILL_POINTS))
def test_kill_9_coordinator_then_rerun_at_once(ref, tmp_path, point):
    m, ref_out = ref
    for rep in range(3):
        out = tmp_path / f"run-{rep}"
        proc = start_build(m, out, "--jobs", "2")
        wait_for(lambda: KILL_POINTS[point](out), point, proc if point != "all complete" else None)
        family = psutil.Process(proc.pid).children(recursive=True) if proc.poll() is None else []
        os.kill(proc.pid, signal.SIGKILL)  # the coordinator only: its shard builders must follow by themselves
        proc.wait()
        for p in out.rglob("shard-*.parquet"):  # whatever is visible is a complete file
            assert p.stat().st_size > 0 and p.read_bytes()[-4:] == b"PAR1"
        rc = []
        rerun = threading.Thread(target=lambda: rc.append(cli(["build", str(m), "--out", str(out), "--jobs", "2",
                                                               "--quiet"])))
        rerun.start()  # at once, while the killed build's processes may still be dying
        try:
            assert_none_alive_within(out, 1.0, family)
        finally:
            rerun.join()
        assert rc == [0], f"{point}, repetition {rep}: rerun exited {rc}"
        assert shard_bytes(out) == shard_bytes(ref_out), f"{point}, repetition {rep}"
        assert not temps(out)
        assert cli(["validate", str(out)]) == 0


def test_two_concurrent_builds_build_each_shard_once(ref, tmp_path):
    m, ref_out = ref
    out = tmp_path / "out"
    a, b = start_build(m, out, "--jobs", "2"), start_build(m, out, "--jobs", "2")
    errs = [p.communicate(timeout=DEADLINE)[1].decode() for p in (a, b)]
    assert (a.returncode, b.returncode) == (0, 0), errs
    assert builds_per_shard(out) == {work_name(n, ".journal"): 1 for n in shard_names(m)}
    assert shard_bytes(out) == shard_bytes(ref_out)
    assert not temps(out)
    assert cli(["validate", str(out)]) == 0


def test_dask_client_killed_mid_build_then_rerun(ref, tmp_path):
    distributed = pytest.importorskip("dask.distributed", reason="dask[distributed] is a dev extra")
    m, ref_out = ref
    out = tmp_path / "out"
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        workers = psutil.Process(os.getpid()).children()
        proc = start_build(m, out, "--backend", "dask", "--scheduler", cluster.scheduler_address)
        wait_for(lambda: done_shards(out) >= 1 and pair_started(out), "a shard done and another started", proc)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        # the tasks the dead client left on the workers race the rerun: the shard locks keep them apart
        assert cli(["build", str(m), "--out", str(out), "--backend", "dask", "--scheduler",
                    cluster.scheduler_address, "--quiet"]) == 0
        assert shard_bytes(out) == shard_bytes(ref_out)
        assert not temps(out)
        for name, lines in journals(out).items():  # every build of a shard ended before the next began
            starts = [i for i, line in enumerate(lines) if line.startswith("build ")]
            for i, j in zip(starts, starts[1:]):
                assert lines[j - 1].split(" ", 1)[0] in ("done", "stopped"), (name, lines)
            assert lines[-1].split(" ", 1)[0] in ("done", "stopped"), (name, lines)  # stopped: after its marker
        # the dead client's shard children are gone (the workers stopped them), the workers are not
        deadline = time.monotonic() + DEADLINE
        while [c for w in workers for c in w.children(recursive=True) if "datagen.executors.child" in c.cmdline()]:
            assert time.monotonic() < deadline
            time.sleep(0.01)


def test_babysitter_stops_its_child_when_told(ref, tmp_path, monkeypatch):
    from datagen.executors.base import ShardCancelled, journal_file, make_tasks, run_for_shard
    from datagen.executors.lock import exclusive
    from datagen.manifest import load_manifest
    from datagen.plan import make_plan

    m, _ = ref
    plan = make_plan(load_manifest(m))
    monkeypatch.setenv("DATAGEN_FAILPOINT", f"{plan.shards[0].pair_ids[0]}=hang")
    task = make_tasks(plan, str(tmp_path / "out"), pair_timeout=300)[0]
    journal, seen = journal_file(task), []

    def stop():
        if journal.exists() and "\npair " in journal.read_text():
            seen.extend(p for p in psutil.Process().children() if "datagen.executors.child" in p.cmdline())
            return True
        return False

    with pytest.raises(ShardCancelled):
        run_for_shard(task, stop)
    assert len(seen) == 1 and not seen[0].is_running()
    assert journal.read_text().splitlines()[-1] == "stopped"
    with exclusive(task.work_file(".lock"), blocking=False) as taken:
        assert taken  # released


def test_child_exits_when_its_stdin_closes(ref, tmp_path, monkeypatch):
    """The portable half of "dies with its babysitter": end of file on the inherited pipe."""
    from dataclasses import asdict

    from datagen.executors.base import journal_file, make_tasks
    from datagen.manifest import load_manifest
    from datagen.plan import make_plan

    m, _ = ref
    plan = make_plan(load_manifest(m))
    monkeypatch.setenv("DATAGEN_FAILPOINT", f"{plan.shards[0].pair_ids[0]}=hang")
    task = make_tasks(plan, str(tmp_path / "out"), pair_timeout=300)[0]
    journal_file(task).parent.mkdir(parents=True)
    child = subprocess.Popen([sys.executable, "-m", "datagen.executors.child", str(task.path)],
                             stdin=subprocess.PIPE, stdout=subprocess.DEVNULL)
    child.stdin.write(json.dumps(asdict(task)).encode() + b"\n")
    child.stdin.flush()
    wait_for(lambda: journal_file(task).exists() and "\npair " in journal_file(task).read_text(), "the hang", child)
    child.stdin.close()
    assert child.wait(timeout=DEADLINE) != 0


# --- locks ------------------------------------------------------------------------------------

def test_file_system_without_flock_is_refused(ref, tmp_path, monkeypatch, capsys):
    import datagen.executors.lock as lock

    def no_flock(fd, op):
        raise OSError(errno.ENOLCK, os.strerror(errno.ENOLCK))

    monkeypatch.setattr(lock.fcntl, "flock", no_flock)
    m, ref_out = ref
    assert cli(["build", str(m), "--out", str(tmp_path / "out"), "--quiet"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "does not support file locks" in err[0] and "ENOLCK" in err[0] and "--no-lock" in err[0]
    assert cli(["build", str(m), "--out", str(tmp_path / "out"), "--quiet", "--no-lock"]) == 0
    assert shard_bytes(tmp_path / "out") == shard_bytes(ref_out)


def test_lock_excludes_threads_of_one_process(tmp_path):
    """flock over NFS is a per-process POSIX lock: threads of one process are kept apart first."""
    from datagen.executors.lock import LockTimeout, exclusive

    path = tmp_path / "x.lock"
    with exclusive(path) as taken:
        assert taken
        got = []
        t = threading.Thread(target=lambda: got.append(_try(lambda: exclusive(path, timeout=0.05))))
        t.start()
        t.join()
        assert isinstance(got[0], LockTimeout) and "this process" in str(got[0])
        with exclusive(path, blocking=False) as again:
            assert again is False
    with exclusive(path, timeout=0) as taken:
        assert taken and path.read_text().startswith(f"{os.getpid()}@")


def _try(make):
    try:
        with make():
            return None
    except Exception as e:
        return e


def test_lock_held_elsewhere_waits_then_times_out(ref, tmp_path, capsys):
    m, ref_out = ref
    out = tmp_path / "out"
    victim = shard_names(m)[2]
    lock_file = out / ".work" / work_name(victim, ".lock")
    lock_file.parent.mkdir(parents=True)
    holder = subprocess.Popen([sys.executable, "-c", f"""
import fcntl, os, socket, sys
fd = os.open({str(lock_file)!r}, os.O_RDWR | os.O_CREAT)
fcntl.flock(fd, fcntl.LOCK_EX)
os.write(fd, f"{{os.getpid()}}@{{socket.gethostname()}}".encode())
print("locked", flush=True)
sys.stdin.read()
"""], stdin=subprocess.PIPE, stdout=subprocess.PIPE)
    try:
        assert holder.stdout.readline() == b"locked\n"
        assert cli(["build", str(m), "--out", str(out), "--quiet", "--lock-timeout", "0.5"]) == 1
        err = capsys.readouterr().err
        assert f"shard {victim}: waiting for pid {holder.pid}" in err
        assert f"still held by pid {holder.pid}" in err and "--lock-timeout" in err
        assert "Traceback" not in err and not (out / "index.json").exists()
        assert sum(marker_valid(p) for p in out.rglob("shard-*.parquet")) >= 1  # the others are kept
    finally:
        holder.stdin.close()
        holder.wait()
    assert cli(["build", str(m), "--out", str(out), "--quiet", "--lock-timeout", "0.5"]) == 0
    assert shard_bytes(out) == shard_bytes(ref_out)


# --- skip only what the same plan built, without reading it ------------------------------------

#: run in a fresh process: plans, builds, reruns twice and prints the bytes the second rerun read
#: (see the test below; one process, so that all three see the same code fingerprint)
READ_COUNTER = """
import json, sys
from pathlib import Path
from datagen.executors.base import build
from datagen.manifest import load_manifest
from datagen.plan import make_plan

def rchar():
    with open("/proc/self/io") as f:
        return int(next(line for line in f if line.startswith("rchar:")).split()[1])

plan = make_plan(load_manifest(sys.argv[1]))
built = build(plan, Path(sys.argv[2]), jobs=2)
first = build(plan, Path(sys.argv[2]))  # a rerun that imports what a rerun imports: not counted
before = rchar()
second = build(plan, Path(sys.argv[2]))
print(json.dumps({"rc": [built, first, second], "read": rchar() - before}))
"""


def test_rerun_of_complete_shards_reads_under_5_percent_of_their_bytes(tmp_path):
    """A rerun decides "complete" from the markers and ``os.stat``: it reads < 5 % of the shards' bytes.

    Measured with ``rchar`` of ``/proc/self/io``: every byte the process got from read(), pread()
    and the like, whoever issued them (Python's ``open``, pyarrow's C++ reader, a thread), so no
    read of a shard escapes it. The rerun runs in a fresh subprocess that plans, then calls
    ``build`` three times: the first builds the folder, the second imports what a rerun imports
    (module sources would count), the third is measured. Its count holds every read of that call (the
    markers, index.json, the manifest, the card's read of one shard's footer, at most 64 KiB):
    an upper bound of the shard bytes read, against 4 shards of about 1 MiB (re-hashing them, as
    before, reads more than all of them)."""
    if not Path("/proc/self/io").exists():
        pytest.skip(reason="needs /proc/<pid>/io (Linux)")
    m = tiny(tmp_path / "big.toml", n_points=16384)
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-c", READ_COUNTER, str(m), str(out)], capture_output=True, text=True,
                       timeout=DEADLINE)
    assert r.returncode == 0, r.stderr
    got = json.loads(r.stdout.strip().splitlines()[-1])
    total = sum(map(len, shard_bytes(out).values()))
    assert got["rc"] == [0, 0, 0] and set(builds_per_shard(out).values()) == {1}  # the reruns built nothing
    assert got["read"] < 0.05 * total, f"the rerun read {got['read']} bytes, the shards hold {total}"


def test_touched_or_replaced_shard_is_rebuilt_the_others_skipped(ref, tmp_path):
    m, ref_out = ref
    out = tmp_path / "out"
    assert cli(["build", str(m), "--out", str(out), "--quiet"]) == 0
    names = shard_names(m)
    os.utime(out / names[0])  # touched: another mtime
    shutil.copy2(out / names[1], tmp_path / "copy")  # the same bytes and mtime, another inode
    os.replace(tmp_path / "copy", out / names[1])
    assert cli(["build", str(m), "--out", str(out), "--quiet"]) == 0
    assert builds_per_shard(out) == {work_name(n, ".journal"): 2 if i < 2 else 1 for i, n in enumerate(names)}
    assert shard_bytes(out) == shard_bytes(ref_out)


def test_verify_rehashes_and_rebuilds_a_corrupted_shard(ref, tmp_path, capsys):
    m, ref_out = ref
    out = tmp_path / "out"
    assert cli(["build", str(m), "--out", str(out), "--quiet"]) == 0
    names = shard_names(m)
    victim = out / names[1]
    st = victim.stat()
    data = bytearray(victim.read_bytes())
    data[len(data) // 2] ^= 0xFF
    victim.write_bytes(bytes(data))  # in place: the same inode and size ...
    os.utime(victim, ns=(st.st_atime_ns, st.st_mtime_ns))  # ... and mtime
    assert cli(["build", str(m), "--out", str(out), "--quiet"]) == 0
    assert victim.read_bytes() == data  # complete by its marker: not read, not rebuilt
    capsys.readouterr()
    assert cli(["validate", str(out), "--jobs", "2"]) == 1  # validate re-hashes
    assert f"{names[1]}: index: sha256 differs from index.json" in capsys.readouterr().out
    assert cli(["build", str(m), "--out", str(out), "--quiet", "--verify", "--jobs", "2"]) == 0
    assert builds_per_shard(out) == {work_name(n, ".journal"): 2 if n == names[1] else 1 for n in names}
    assert shard_bytes(out) == shard_bytes(ref_out)
    assert cli(["validate", str(out), "--jobs", "2"]) == 0


def test_changed_code_rebuilds_complete_shards(ref, tmp_path, monkeypatch):
    import datagen.fingerprint

    m, _ = ref
    out = tmp_path / "out"
    assert cli(["build", str(m), "--out", str(out), "--quiet"]) == 0
    assert cli(["build", str(m), "--out", str(out), "--quiet"]) == 0
    assert set(builds_per_shard(out).values()) == {1}  # complete: skipped
    before = {p.name: json.loads(p.read_text())["task_hash"] for p in out.rglob("*.done.json")}
    monkeypatch.setattr(datagen.fingerprint, "code_fingerprint", lambda: "another version of the code")
    assert cli(["build", str(m), "--out", str(out), "--quiet"]) == 0
    assert set(builds_per_shard(out).values()) == {2}  # every shard rebuilt
    after = {p.name: json.loads(p.read_text())["task_hash"] for p in out.rglob("*.done.json")}
    assert before.keys() == after.keys() and not set(before.values()) & set(after.values())
    assert cli(["validate", str(out)]) == 0


def test_changed_geometry_rebuilds_to_the_new_bytes(ref, tmp_path):
    m, ref_out = ref
    out = copy_of(ref_out, tmp_path / "out")
    m2 = tiny(tmp_path / "tiny.toml", n_points=128)  # the same dataset, edited
    assert cli(["build", str(m2), "--out", str(out), "--quiet"]) == 0
    assert cli(["build", str(m2), "--out", str(tmp_path / "fresh"), "--quiet"]) == 0
    assert shard_bytes(out) == shard_bytes(tmp_path / "fresh") != shard_bytes(ref_out)
    assert set(builds_per_shard(out).values()) == {2}
    assert cli(["validate", str(out)]) == 0


def test_fewer_shards_remove_the_stale_ones(ref, tmp_path):
    m, ref_out = ref
    out = copy_of(ref_out, tmp_path / "out")
    m2 = tiny(tmp_path / "m.toml", max_sources=2)  # same dataset name, 2 of the 4 shards
    assert cli(["build", str(m2), "--out", str(out), "--quiet"]) == 0
    assert len(shard_names(m2)) == 2 and set(shard_names(m2)) < set(shard_names(m))
    assert sorted(shard_bytes(out)) == sorted(shard_names(m2))
    assert len(list(out.rglob("*.done.json"))) == 2
    assert cli(["validate", str(out)]) == 0


def test_another_manifest_is_refused_unless_force(ref, other, tmp_path, capsys):
    m, ref_out = ref
    om, other_out = other
    out = copy_of(ref_out, tmp_path / "out")
    capsys.readouterr()
    assert cli(["build", str(om), "--out", str(out), "--quiet"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    mine, theirs = (json.loads((d / "index.json").read_text())["manifest_hash"] for d in (ref_out, other_out))
    assert len(err) == 1 and "'tiny'" in err[0] and "'other'" in err[0] and mine in err[0] and theirs in err[0]
    assert "--force" in err[0]
    assert shard_bytes(out) == shard_bytes(ref_out)  # nothing touched
    assert cli(["build", str(om), "--out", str(out), "--quiet", "--force"]) == 0
    assert shard_bytes(out) == shard_bytes(other_out)
    assert cli(["validate", str(out)]) == 0


def test_validate_fails_on_a_hand_mixed_folder(ref, other, tmp_path, capsys):
    m, ref_out = ref
    om, other_out = other
    out = copy_of(ref_out, tmp_path / "out")
    victim, theirs_name = shard_names(m)[1], shard_names(om)[1]
    shutil.copy(other_out / theirs_name, out / victim)
    assert cli(["validate", str(out)]) == 1
    assert f"{victim}: index: " in capsys.readouterr().out  # size or sha256 differ from the index
    # the index rewritten to the mixed files' sizes and hashes: the shard's provenance still disagrees
    index = json.loads((out / "index.json").read_text())
    theirs = json.loads((other_out / "index.json").read_text())
    entry = next(s for s in index["shards"] if s["path"] == victim)
    entry.update({k: next(s for s in theirs["shards"] if s["path"] == theirs_name)[k] for k in ("sha256", "bytes", "rows")})
    (out / "index.json").write_text(json.dumps(index))
    assert cli(["validate", str(out)]) == 1
    text = capsys.readouterr().out
    assert f"{victim}: provenance:" in text and entry["task_hash"] in text
    assert cli(["validate", str(ref_out)]) == 0


# --- exit codes and one-line errors ------------------------------------------------------------

def test_disk_full_in_a_shard_builder_is_one_line_and_exit_1(ref, tmp_path, monkeypatch, capsys):
    from datagen.manifest import load_manifest
    from datagen.plan import make_plan

    m, ref_out = ref
    out = tmp_path / "out"
    victim = make_plan(load_manifest(m)).shards[1]
    monkeypatch.setenv("DATAGEN_FAILPOINT", f"{victim.pair_ids[0]}=enospc")
    assert cli(["build", str(m), "--out", str(out), "--quiet"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "Traceback" not in "\n".join(err), err
    assert err[0].startswith(f"datagen build: error: shard {victim.name}: ")
    assert f".{Path(victim.name).name}.tmp-" in err[0] and "No space left on device (ENOSPC)" in err[0]
    assert "rerun" in err[1]
    assert marker_valid(out / shard_names(m)[0])  # complete shards kept
    assert not (out / victim.name).exists() and not (out / "index.json").exists() and not temps(out)
    assert cli(["validate", str(out)]) == 1  # the index is missing
    monkeypatch.delenv("DATAGEN_FAILPOINT")
    assert cli(["build", str(m), "--out", str(out), "--quiet"]) == 0
    assert shard_bytes(out) == shard_bytes(ref_out)


def test_coordination_oserror_fails_that_shard_only_exit_3(ref, tmp_path, capsys):
    m, ref_out = ref
    out = tmp_path / "out"
    names = shard_names(m)
    bad = out / ".work" / work_name(names[2], ".journal")
    bad.mkdir(parents=True)  # the babysitter cannot append to its journal
    assert cli(["build", str(m), "--out", str(out), "--quiet", "--jobs", "2"]) == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and err[0] == (f"datagen build: error: shard {names[2]}: {bad}: "
                                        f"Is a directory (EISDIR)"), err
    assert sorted(shard_bytes(out)) == sorted(names[:2] + names[3:])  # the others complete
    bad.rmdir()
    assert cli(["build", str(m), "--out", str(out), "--quiet"]) == 0
    assert shard_bytes(out) == shard_bytes(ref_out)


def test_unwritable_output_folder_exits_1_not_2(ref, tmp_path, capsys):
    m, _ = ref
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    assert cli(["build", str(m), "--out", str(blocker / "out"), "--quiet"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(blocker) in err[0] and "ENOTDIR" in err[0]


def test_write_errors_name_the_file(tmp_path, monkeypatch):
    """write(), fsync() and pyarrow raise OSErrors without a file name: the writer adds it."""
    import datagen.shards.writer as writer

    def full(fd):
        raise OSError(errno.ENOSPC, "Error writing bytes to file. Detail: [errno 28] No space left on device")

    monkeypatch.setattr(writer.os, "fsync", full)
    with pytest.raises(OSError) as e:
        writer.atomic_write_bytes(tmp_path / "index.json", b"{}")
    assert (e.value.errno, e.value.filename) == (errno.ENOSPC, str(writer.temp_path(tmp_path / "index.json")))
    assert not list(tmp_path.iterdir())
