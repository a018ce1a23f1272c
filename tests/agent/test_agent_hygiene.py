"""asyncio hygiene of the agent: the watchdog follows supervision, state is written off the loop,
MISSION_CURRENT wakes waiters without stray tasks."""

from __future__ import annotations

import asyncio
from dataclasses import replace
from pathlib import Path

from umca.agent.app import SUPERVISION_PERIOD_S, SUPERVISION_ROUND_LIMIT_S, Agent
from umca.agent.config import AgentConfig, AgentSettings
from umca.agent.mission_io import load_domain, load_mission
from umca.modules.mission_control import Flight
from umca.modules.perception import World

REPO = Path(__file__).resolve().parents[2]


def agent(tmp_path: Path) -> Agent:
    config = AgentConfig(agent=AgentSettings(state_dir=tmp_path / "state"))
    return Agent(config, load_domain(), mission=load_mission(REPO / "config" / "missions" / "basic.yaml"))


async def test_the_watchdog_is_fed_only_while_supervision_runs(tmp_path: Path) -> None:
    a = agent(tmp_path)
    now = asyncio.get_running_loop().time()
    a._supervised_t = now
    assert a._supervision_alive()
    a._supervised_t = now - 3 * SUPERVISION_PERIOD_S - 2.0  # rounds stopped coming
    assert not a._supervision_alive()
    a._supervising = True  # ... but one is busy with a replan
    assert a._supervision_alive()
    a._supervised_t = now - SUPERVISION_ROUND_LIMIT_S - 1.0  # busy for too long: stuck
    assert not a._supervision_alive()


async def test_state_is_written_by_the_persist_task_latest_wins(tmp_path: Path) -> None:
    a = agent(tmp_path)
    assert a.initial_mission is not None
    a.control = replace(a.control, world=World(a.initial_mission))
    task = asyncio.get_running_loop().create_task(a._persist_loop())
    a.control = replace(a.control, flight=Flight.PLANNED)
    a._persist()
    a.control = replace(a.control, flight=Flight.AIRBORNE)
    a._persist()  # coalesced with the one before
    assert a.store.load() is None  # nothing written inside the caller: the disk is the task's job
    # A wide deadline: the write is a worker thread's fsync, which a loaded CI machine has taken
    # more than a second to get to (the order is what is asserted, not the speed).
    deadline = asyncio.get_running_loop().time() + 30.0
    while asyncio.get_running_loop().time() < deadline:
        await asyncio.sleep(0.01)
        if (saved := a.store.load()) is not None and saved["phase"] == "airborne":
            break
    assert a.store.load()["phase"] == "airborne"
    a.control = replace(a.control, flight=Flight.FINISHED)
    a._persist()
    task.cancel()  # shutdown: the last state still reaches the disk
    await asyncio.gather(task, return_exceptions=True)
    assert a.store.load()["phase"] == "finished"


async def test_mission_current_wakes_every_waiter_without_a_task(tmp_path: Path) -> None:
    a = agent(tmp_path)
    waiter = a._current_changed
    tasks_before = len(asyncio.all_tasks())
    a._notify_current()
    assert waiter.is_set() and not a._current_changed.is_set()
    assert len(asyncio.all_tasks()) == tasks_before
