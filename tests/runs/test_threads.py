"""A built algorithm leaves every numerical library of the process on one thread."""

from __future__ import annotations

import numpy as np
import torch
from threadpoolctl import threadpool_info, threadpool_limits

from qnm_hw.core.config import load_config
from qnm_hw.runs.driver import env_spec, make_algorithm, make_env


def test_make_algorithm_limits_blas_openmp_and_torch_to_one_thread():
    config = load_config(preset="demo", overrides={"algo": "random"})
    env = make_env(config)
    old_torch = torch.get_num_threads()
    # Two threads first, so the test fails on a machine where one is the default too;
    # the context restores this process's limits afterwards.
    with threadpool_limits(limits=2):
        torch.set_num_threads(2)
        np.ones((64, 64)) @ np.ones((64, 64))  # numpy's BLAS is loaded and running
        try:
            algo = make_algorithm(config, env_spec(env))
            algo.close()
            threads = {pool["filepath"]: pool["num_threads"] for pool in threadpool_info()}
            assert threads, "no BLAS/OpenMP runtime found: nothing was checked"
            assert set(threads.values()) == {1}, threads
            assert torch.get_num_threads() == 1
        finally:
            torch.set_num_threads(old_torch)
            env.close()
