"""The compiled kernels' cache folder follows the sources (tracker/numba_cache.py)."""
import os
import subprocess
import sys
import time
from pathlib import Path

from tracker import numba_cache
from tracker.paths import REPO_ROOT


def _tree(root: Path) -> None:
    for rel, text in (("tracker/a.py", "x = 1\n"), ("tracker/sub/b.py", "y = 2\n"), ("retarget/c.py", "z = 3\n")):
        p = root / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)


def test_the_digest_changes_with_any_source_of_the_packages(tmp_path):
    _tree(tmp_path)
    d0 = numba_cache.sources_digest(tmp_path)
    assert len(d0) == 16 and d0 == numba_cache.sources_digest(tmp_path)
    (tmp_path / "tracker/sub/b.py").write_text("y = 3\n")  # a helper in another file than a kernel's
    d1 = numba_cache.sources_digest(tmp_path)
    assert d1 != d0
    (tmp_path / "retarget/c.py").write_text("z = 4\n")
    d2 = numba_cache.sources_digest(tmp_path)
    assert d2 != d1
    (tmp_path / "tracker/sub/b.py").rename(tmp_path / "tracker/b2.py")  # a file moved: another version
    assert numba_cache.sources_digest(tmp_path) != d2
    (tmp_path / "notes.txt").write_text("not a source")
    d3 = numba_cache.sources_digest(tmp_path)
    (tmp_path / "notes.txt").write_text("still not a source")
    assert numba_cache.sources_digest(tmp_path) == d3


def test_old_folders_are_pruned_to_the_most_recent(tmp_path):
    base = tmp_path / "numba"
    for k in range(7):
        (base / f"old{k}").mkdir(parents=True)
        t = time.time() - 1000 + k
        os.utime(base / f"old{k}", (t, t))
    cur = base / "current"
    cur.mkdir()
    numba_cache._prune(base, cur)
    left = sorted(p.name for p in base.iterdir())
    assert left == sorted(["current"] + [f"old{k}" for k in (6, 5, 4)][:numba_cache.KEEP - 1])


def _cache_dir_in_child(env: dict) -> str:
    # numba reloads its configuration from the environment when a NUMBA_ variable has changed
    # (a thread count set around a child's start, say): the folder must survive that
    code = ("import os, tracker, numba, numba.core.config as c; os.environ['NUMBA_NUM_THREADS'] = '1'; "
            "c.reload_config(); print(numba.config.CACHE_DIR)")
    out = subprocess.run([sys.executable, "-c", code], env=env, cwd=REPO_ROOT, capture_output=True, text=True,
                         check=True)
    return out.stdout.strip().splitlines()[-1]


def test_importing_the_tracker_points_numba_at_the_folder_of_these_sources(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env["XDG_CACHE_HOME"] = str(tmp_path)
    got = Path(_cache_dir_in_child(env))
    assert got == tmp_path / "synergy-teleop" / "numba" / numba_cache.sources_digest(REPO_ROOT)
    assert got.is_dir()
    # a kernel compiled in the child lands there, not beside its source
    code = "import tracker.model.rotations as r; r.exp_so3([0.1, 0.2, 0.3])"
    subprocess.run([sys.executable, "-c", code], env=env, cwd=REPO_ROOT, check=True)
    assert any(got.rglob("rotations._exp_so3_kernel*.nbi"))
    # the user's own choice is kept
    env["NUMBA_CACHE_DIR"] = str(tmp_path / "mine")
    assert _cache_dir_in_child(env) == str(tmp_path / "mine")


def test_a_folder_that_cannot_be_made_is_a_warning_and_numba_keeps_its_default(tmp_path, monkeypatch, caplog):
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    blocker = tmp_path / "not_a_folder"
    blocker.write_text("a file where the cache folder would go")
    with caplog.at_level("WARNING", logger="tracker.numba_cache"):
        assert numba_cache.configure(cache_root=blocker) is None
    assert "not usable" in caplog.text and "NUMBA_CACHE_DIR" not in os.environ
