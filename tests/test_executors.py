"""The executors of telemicro_contract.executors: same results in the same order on every one,
errors and timeouts reported per task, bad settings refused."""
import time

import pytest

import executor_tasks as tasks
from telemicro_contract.errors import InputError
from telemicro_contract.executors import (SCHEDULER_ENV, DaskExecutor, LocalPool, SerialExecutor,
                                          get_executor)

# wall-clock sensitive (real-time loop, deadlines, timeouts): `make test` runs it alone after the parallel phase
pytestmark = pytest.mark.timing

ARGS = [0.5, 2.0, 3.0, 7.25, 11.0, 13.5, 0.125]


@pytest.fixture(params=["serial", "local-pool", "dask"])
def executor(request):
    if request.param == "serial":
        ex = SerialExecutor()
    elif request.param == "local-pool":
        ex = LocalPool(2)
    else:
        ex = DaskExecutor(request.getfixturevalue("dask_client"))
    with ex:
        yield ex


def test_map_same_bits_in_argument_order(executor):
    out = executor.map(tasks.square_root_digits, ARGS)
    assert [r.index for r in out] == list(range(len(ARGS)))
    assert all(r.ok and r.error == "" for r in out)
    # bit for bit the value this process computes
    assert [r.value.hex() for r in out] == [tasks.square_root_digits(a).hex() for a in ARGS]


def test_imap_yields_every_task_once(executor):
    seen = sorted(r.index for r in executor.imap(tasks.square_root_digits, ARGS))
    assert seen == list(range(len(ARGS)))


def test_error_is_the_tasks_result_not_the_callers(executor):
    out = executor.map(tasks.fail_on_two, [0, 1, 2, 3])
    assert [r.status for r in out] == ["ok", "ok", "error", "ok"]
    assert out[2].error == "ValueError: two is refused" and out[2].value is None
    assert [r.value for r in out if r.ok] == [0, 1, 3]


def test_timeout_stops_only_the_slow_task(executor):
    t0 = time.perf_counter()
    out = executor.map(tasks.sleep_then_return, [0.05, 30.0, 0.1], timeout=1.5)
    wall = time.perf_counter() - t0
    assert [r.status for r in out] == ["ok", "timeout", "ok"]
    assert out[1].error == "stopped after 1.5 s" and out[1].seconds == 1.5
    assert out[0].value == 0.05 and out[2].value == 0.1
    assert wall < 15.0, f"the 30 s task was not stopped ({wall:.1f} s)"
    # the executor goes on working after a stopped task
    assert [r.value for r in executor.map(tasks.fail_on_two, [5, 6])] == [5, 6]


def test_a_dying_worker_is_reported_and_replaced():
    with LocalPool(2) as ex:
        out = ex.map(tasks.die_on_one, [0, 1, 2])
        assert [r.status for r in out] == ["ok", "error", "ok"]
        assert "worker process died" in out[1].error
        assert [r.value for r in ex.map(tasks.die_on_one, [4, 5])] == [4, 5]
    # in a forked child (serial with a timeout) too
    out = SerialExecutor().map(tasks.die_on_one, [1, 2], timeout=10)
    assert out[0].status == "error" and "died" in out[0].error and out[1].value == 2


def test_get_executor_choices(monkeypatch):
    monkeypatch.delenv(SCHEDULER_ENV, raising=False)
    assert isinstance(get_executor(workers=1), SerialExecutor)
    with get_executor(workers=2) as ex:
        assert isinstance(ex, LocalPool) and ex.workers == 2 and ex.describe() == {
            "executor": "local-pool", "workers": 2}
    with pytest.raises(InputError, match="--workers must be >= 1"):
        get_executor(workers=0)
    with pytest.raises(InputError, match="with --scheduler the Dask workers decide"):
        get_executor("tcp://127.0.0.1:1", workers=2)


def test_environment_variable_selects_dask(monkeypatch, dask_client):
    monkeypatch.setenv(SCHEDULER_ENV, dask_client.scheduler.address)
    with get_executor() as ex:
        assert isinstance(ex, DaskExecutor) and ex.workers == 2
        assert ex.describe()["scheduler"] == dask_client.scheduler.address
        assert [r.value for r in ex.map(tasks.fail_on_two, [7])] == [7]


def test_unreachable_scheduler_is_bad_input():
    with pytest.raises(InputError, match=r"--scheduler 'tcp://127.0.0.1:9': cannot connect"):
        DaskExecutor("tcp://127.0.0.1:9", connect_timeout=1.0)


@pytest.mark.parametrize("bad", [0, -1.0, float("nan")])
def test_bad_timeout_is_refused(bad):
    with pytest.raises(InputError, match="task timeout must be > 0 s"):
        SerialExecutor().map(tasks.fail_on_two, [1], timeout=bad)
