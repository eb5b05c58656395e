"""steer_model.blas: one OpenBLAS thread inside the block, the counts restored after."""

import threading

import numpy as np

from steer_model import blas


def test_single_threaded_sets_one_thread_and_restores_the_counts():
    before = blas.openblas_threads()
    assert before, 'numpy and scipy bundle OpenBLAS: it should be found'
    with blas.single_threaded():
        assert blas.openblas_threads() == [1] * len(before)
        with blas.single_threaded():                 # re-entrant
            assert blas.openblas_threads() == [1] * len(before)
        assert blas.openblas_threads() == [1] * len(before)
        x = np.random.default_rng(0).standard_normal((3000, 30))
        np.testing.assert_allclose(np.linalg.svd(x, compute_uv=False)[0] ** 2,
                                   np.linalg.eigvalsh(x.T @ x)[-1], rtol=1e-10)
    assert blas.openblas_threads() == before


def test_single_threaded_blocks_in_threads_share_the_setting():
    before = blas.openblas_threads()
    inside, release = threading.Event(), threading.Event()

    def worker():
        with blas.single_threaded():
            inside.set()
            release.wait(10)

    thread = threading.Thread(target=worker)
    thread.start()
    assert inside.wait(10)
    with blas.single_threaded():
        pass                                         # leaving first does not restore
    assert blas.openblas_threads() == [1] * len(before)
    release.set()
    thread.join(10)
    assert blas.openblas_threads() == before


def _wait_policy_in_a_fresh_process(environment):
    import os
    import subprocess
    import sys
    env = {k: v for k, v in os.environ.items() if k != 'OMP_WAIT_POLICY'}
    env.update(environment)
    code = ('import os, numpy, numba, steer_model\n'
            '@numba.njit(parallel=True)\n'
            'def total(x):\n'
            '    s = 0.0\n'
            '    for i in numba.prange(x.size):\n'
            '        s += x[i]\n'
            '    return s\n'
            'assert total(numpy.ones(1000)) == 1000.0\n'
            'print(os.environ.get("OMP_WAIT_POLICY"), steer_model.openmp.wait_policy())\n')
    done = subprocess.run([sys.executable, '-c', code], env=env, capture_output=True,
                          text=True, check=True)
    return done.stdout.split()


def test_openmp_threads_sleep_unless_the_environment_says_otherwise():
    # set on import, before a parallel kernel loads OpenMP (steer_model.openmp)
    assert _wait_policy_in_a_fresh_process({}) == ['PASSIVE', 'PASSIVE']
    assert _wait_policy_in_a_fresh_process({'OMP_WAIT_POLICY': 'ACTIVE'}) == ['ACTIVE'] * 2
