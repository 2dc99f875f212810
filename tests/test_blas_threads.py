"""One BLAS thread for the tracker's tiny systems, whichever is imported first: numpy or tracker."""
import json
import os
import subprocess
import sys

from tracker.paths import REPO_ROOT

CODE = ("import numpy, tracker, json; from threadpoolctl import threadpool_info; "
        "print(json.dumps([p['num_threads'] for p in threadpool_info() if p['user_api'] == 'blas']))")


def _blas_threads(env_extra: dict, code: str = CODE) -> list:
    env = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")}
    env.update(env_extra)
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO_ROOT, env=env, capture_output=True, text=True,
                         check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_numpy_imported_first_still_gets_one_blas_thread():
    if (os.cpu_count() or 1) < 2:
        import pytest

        pytest.skip("one core: OpenBLAS never starts a second thread, so the test could not fail")
    threads = _blas_threads({})
    assert threads and all(n == 1 for n in threads)
    # and with tracker first, as teleop imports it
    first = _blas_threads({}, CODE.replace("import numpy, tracker", "import tracker, numpy"))
    assert first and all(n == 1 for n in first)


def test_a_users_own_blas_setting_is_left_alone():
    if (os.cpu_count() or 1) < 2:
        import pytest

        pytest.skip("one core: OpenBLAS never starts a second thread")
    assert all(n == 2 for n in _blas_threads({"OPENBLAS_NUM_THREADS": "2"}))
    # another library's variable counts as the user's setting too
    assert all(n == 2 for n in _blas_threads({"MKL_NUM_THREADS": "1"}))


def test_without_threadpoolctl_numpy_first_warns_and_imports():
    """An install without threadpoolctl: importing the tracker after numpy still works, with a
    warning that says what to do."""
    code = ("import sys; sys.modules['threadpoolctl'] = None; import logging; logging.basicConfig(); "
            "import numpy, tracker; print('imported')")
    env = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS",
                                                            "MKL_NUM_THREADS", "BLIS_NUM_THREADS")}
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO_ROOT, env=env, capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip().endswith("imported")
    assert "threadpoolctl is missing" in out.stderr and "OPENBLAS_NUM_THREADS=1" in out.stderr
