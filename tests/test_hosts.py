"""vhmpc_jax.hosts: which multi-process run the environment asks for, and the batch digest.

The runs themselves (real processes on loopback) are in tests/test_jax.py
(``test_runner_uses_the_devices_of_several_processes``)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vhmpc_jax import hosts


def test_no_variables_is_one_process():
    assert hosts.settings({}) is None
    assert hosts.settings({"VHMPC_DISTRIBUTED": "off"}) is None


def test_explicit_run_gives_the_initialize_arguments():
    env = {"JAX_COORDINATOR_ADDRESS": "10.0.0.1:1234", "JAX_NUM_PROCESSES": "4", "JAX_PROCESS_ID": "3"}
    assert hosts.settings(env) == {
        "coordinator_address": "10.0.0.1:1234",
        "num_processes": 4,
        "process_id": 3,
    }
    # JAX's cluster detection supplies what is not set
    assert hosts.settings({"VHMPC_DISTRIBUTED": "auto"}) == {}


@pytest.mark.parametrize(
    ("env", "names"),
    [
        (
            {"JAX_COORDINATOR_ADDRESS": "10.0.0.1", "JAX_NUM_PROCESSES": "2", "JAX_PROCESS_ID": "0"},
            "host:port",
        ),
        ({"JAX_COORDINATOR_ADDRESS": "h:1", "JAX_NUM_PROCESSES": "2"}, "JAX_PROCESS_ID"),
        ({"JAX_COORDINATOR_ADDRESS": "h:1", "JAX_NUM_PROCESSES": "two", "JAX_PROCESS_ID": "0"}, "'two'"),
        ({"JAX_COORDINATOR_ADDRESS": "h:1", "JAX_NUM_PROCESSES": "2", "JAX_PROCESS_ID": "2"}, "0 <= id < "),
        ({"JAX_COORDINATOR_ADDRESS": "h:1", "JAX_NUM_PROCESSES": "0", "JAX_PROCESS_ID": "0"}, "at least 1"),
        ({"JAX_PROCESS_ID": "1"}, "JAX_COORDINATOR_ADDRESS is not"),
        ({"VHMPC_DISTRIBUTED": "yes"}, "'auto'"),
    ],
)
def test_bad_environment_names_the_variable(env, names):
    with pytest.raises(ValueError, match=names.replace("(", r"\(")):
        hosts.settings(env)


def test_one_process_run_needs_no_check():
    hosts.check_same({"a": np.zeros(3)}, "anything")  # one process: nothing to compare


@settings(max_examples=100, deadline=None)
@given(
    a=st.lists(st.floats(-1e6, 1e6), min_size=1, max_size=6),
    i=st.integers(0, 5),
    delta=st.floats(1e-3, 1e3),
)
def test_digest_sees_any_changed_value_shape_or_type(a, i, delta):
    # A process whose batch differs in one value, its shape or its type must not pass
    # check_same: the digests it compares differ.
    x = np.asarray(a)
    d = hosts.digest({"x": x, "n": np.int32(3)})
    assert np.array_equal(d, hosts.digest({"x": x.copy(), "n": np.int32(3)}))
    y = x.copy()
    y[i % len(y)] += delta  # |x| <= 1e6: a change of 1e-3 or more is representable
    assert not np.array_equal(d, hosts.digest({"x": y, "n": np.int32(3)}))
    assert not np.array_equal(d, hosts.digest({"x": x.astype(np.float32), "n": np.int32(3)}))
    assert not np.array_equal(d, hosts.digest({"x": x[None], "n": np.int32(3)}))
    assert not np.array_equal(d, hosts.digest({"x": x, "n": np.int32(4)}))
