"""The agent's shell with scripted fakes of its ports: lanes, preemption, replies, persistence.

Mission control's decisions are tested in ``tests/modules/test_mission_control.py``; here the
wiring is: does a safety event reach the vehicle at once while an upload is being retried, is
every event answered once, does the state reach the store.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
from collections.abc import AsyncIterator
from pathlib import Path

import pytest
from fakes import FakeBroker, FakeVehicle, MemoryStore, UploadStep

from umca.agent import app
from umca.agent.app import Agent
from umca.agent.config import AgentConfig, AgentSettings
from umca.agent.mission_io import load_domain, load_mission

REPO = Path(__file__).resolve().parents[2]
SAFETY_BUDGET_S = 0.2  # issue 8: pause / return_home commanded within 200 ms of receipt
_ids = itertools.count(1)


def event(kind: str, **fields: object) -> dict[str, object]:
    return {"v": 1, "id": f"op-{next(_ids)}", "type": kind, **fields}


@contextlib.asynccontextmanager
async def flying_agent(tmp_path: Path, vehicle: FakeVehicle, store: MemoryStore | None = None,
                       broker: FakeBroker | None = None,
                       **settings: object) -> AsyncIterator[tuple[Agent, FakeBroker]]:
    """The agent with fakes, its start-up mission uploaded and the vehicle in the air."""
    broker = broker or FakeBroker()
    config = AgentConfig(agent=AgentSettings(state_dir=tmp_path / "state", **settings))  # type: ignore[arg-type]
    agent = Agent(config, load_domain(), mission=load_mission(REPO / "config" / "missions" / "basic.yaml"),
                  vehicle=lambda: vehicle, broker=lambda: broker, store=store or MemoryStore())
    task = asyncio.get_running_loop().create_task(agent.run())
    try:
        async with asyncio.timeout(10):
            while not (vehicle.in_air and agent.phase == "airborne" and vehicle.mode == "mission"):
                await asyncio.sleep(0.02)
        yield agent, broker
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task


async def until(condition, timeout: float = 10.0) -> None:  # type: ignore[no-untyped-def]
    async with asyncio.timeout(timeout):
        while not condition():
            await asyncio.sleep(0.005)


ADD = {"id": "T9", "at": [60.0, 40.0], "task": "photo"}


@pytest.mark.parametrize("safety", ["pause", "return_home"])
async def test_a_safety_event_is_commanded_within_200_ms_while_an_upload_is_retried(tmp_path: Path,
                                                                                  safety: str) -> None:
    # A lossy link: each attempt of the replan's upload times out after 2 s, three times over.
    vehicle = FakeVehicle()
    async with flying_agent(tmp_path, vehicle) as (agent, broker):
        vehicle.uploads = [UploadStep(2.0, fails=True)] * 3
        uploads_before = len(vehicle.called("upload"))
        change = event("add_target", target=ADD)
        broker.send(change)
        await until(lambda: len(vehicle.called("upload")) == uploads_before + 1)
        await asyncio.sleep(0.5)  # into the first attempt's timeout
        t0 = broker.send(event(safety))
        if safety == "pause":
            await until(lambda: vehicle.called("hold"), timeout=5)
            commanded = vehicle.called("hold")[0].t
        else:
            # The way home: planned and its upload started (no hold, no blind RTL).
            await until(lambda: len(vehicle.called("upload")) >= uploads_before + 2, timeout=5)
            commanded = vehicle.called("upload")[-1].t
        assert commanded - t0 < SAFETY_BUDGET_S, f"{safety} commanded {1e3 * (commanded - t0):.0f} ms after receipt"
        assert vehicle.called("cancel_upload"), "the replan's transfer was abandoned"
        superseded = await broker.reply(str(change["id"]))
        assert superseded["result"] == "failed" and f"superseded by {safety}" in superseded["reason"]
        if safety == "pause":
            assert agent.paused and agent.control.phase.value == "paused by the operator"
        else:
            await until(lambda: agent.returning_home and agent.control.phase.value == "returning home")


async def test_a_safety_event_during_a_retry_planned_again_answers_the_event_once(tmp_path: Path) -> None:
    # In flight each retry is planned again (mission control) and uploaded from within the failed
    # attempt's handling: a pause during the second attempt cancels both, and must be reported once.
    vehicle = FakeVehicle()
    async with flying_agent(tmp_path, vehicle) as (agent, broker):
        vehicle.uploads = [UploadStep(0.2, fails=True), UploadStep(3.0, fails=True)]
        uploads_before = len(vehicle.called("upload"))
        change = event("add_target", target=ADD)
        broker.send(change)
        await until(lambda: len(vehicle.called("upload")) == uploads_before + 2)  # the second attempt
        pause = event("pause")
        broker.send(pause)
        assert (await broker.reply(str(pause["id"])))["result"] == "accepted"
        superseded = await broker.reply(str(change["id"]))
        assert superseded["result"] == "failed" and "superseded by pause" in superseded["reason"]
        await asyncio.sleep(0.3)
        assert len(broker.replies(str(change["id"]))) == 1
        assert agent.paused and not vehicle.called("resume")


async def test_every_event_is_answered_once_and_a_redelivery_gets_the_same_answer(tmp_path: Path) -> None:
    vehicle = FakeVehicle()
    async with flying_agent(tmp_path, vehicle) as (_, broker):
        change = event("add_target", target=ADD)
        broker.send(change)
        broker.send(change)  # QoS 1 redelivery while it waits: ignored
        first = await broker.reply(str(change["id"]))
        assert first["result"] == "replanned"
        await asyncio.sleep(0.2)
        assert len(broker.replies(str(change["id"]))) == 1
        broker.send(change)  # after the answer: the same answer again, not a second replan
        await until(lambda: len(broker.replies(str(change["id"]))) == 2)
        assert broker.replies(str(change["id"]))[1] == first
        assert len([c for c in vehicle.called("upload")]) == 2  # start-up mission + one replan


class SlowSpeedVehicle(FakeVehicle):
    """Its speed command waits until the test lets it go: the replan is answered, not yet over."""

    def __init__(self) -> None:
        super().__init__()
        self.speed_gate = asyncio.Event()
        self.speed_gate.set()

    async def set_speed(self, speed_m_s: float) -> None:
        await super().set_speed(speed_m_s)
        await self.speed_gate.wait()


async def test_an_event_answered_before_its_handling_ends_is_not_answered_again_after_a_flood(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # Seen in CI (test_hostile_storm): the replan's reply comes before its speed command; while that
    # waited on the vehicle, a flood's busy refusals pushed the reply out of the bounded memory of
    # replies, and the agent took the event for unanswered ("no outcome recorded").
    monkeypatch.setattr(app, "REMEMBERED_REPLIES", 4)
    vehicle = SlowSpeedVehicle()
    async with flying_agent(tmp_path, vehicle, max_queued_events=1) as (_, broker):
        vehicle.speed_gate.clear()
        speeds = len(vehicle.called("set_speed"))
        change = event("add_target", target=ADD)
        broker.send(change)
        assert (await broker.reply(str(change["id"])))["result"] == "replanned"
        await until(lambda: len(vehicle.called("set_speed")) > speeds)  # answered, still being handled
        queued = event("add_target", target={**ADD, "id": "T10", "at": [80.0, 40.0]})
        broker.send(queued)
        flood = [event("add_target", target={**ADD, "id": f"F{n}"}) for n in range(8)]
        for e in flood:
            broker.send(e)
        for e in flood:
            assert (await broker.reply(str(e["id"])))["result"] == "rejected"  # busy: the queue is full
        vehicle.speed_gate.set()
        await broker.reply(str(queued["id"]))
        await asyncio.sleep(0.1)
        assert [r["result"] for r in broker.replies(str(change["id"]))] == ["replanned"]


async def test_the_flight_state_reaches_the_store_and_a_restart_resumes_it(tmp_path: Path) -> None:
    store = MemoryStore()
    async with flying_agent(tmp_path, FakeVehicle(), store) as (_, broker):
        pause = event("pause")
        broker.send(pause)
        assert (await broker.reply(str(pause["id"])))["result"] == "accepted"
        await until(lambda: store.state is not None and store.state["paused"])
    assert store.state is not None and store.state["phase"] == "airborne"
    # Restarted in the air: the saved pause is the agent's own hold, and no mission is started.
    vehicle = FakeVehicle(in_air=True)
    vehicle.mode = "hold"
    broker = FakeBroker()
    config = AgentConfig(agent=AgentSettings(state_dir=tmp_path / "state"))
    agent = Agent(config, load_domain(), vehicle=lambda: vehicle, broker=lambda: broker, store=store)
    task = asyncio.get_running_loop().create_task(agent.run())
    try:
        await until(lambda: len(vehicle.called("upload")) == 1)  # the restart replan
        await asyncio.sleep(0.3)
        assert agent.paused and agent.authority.control.value == "agent"
        assert not vehicle.called("resume") and vehicle.mode == "hold"
        resume = event("resume")
        broker.send(resume)
        assert (await broker.reply(str(resume["id"])))["result"] == "accepted"
        assert vehicle.called("resume")
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task


async def test_a_pilot_takeover_cancels_the_replan_in_progress(tmp_path: Path) -> None:
    vehicle = FakeVehicle()
    async with flying_agent(tmp_path, vehicle) as (agent, broker):
        vehicle.uploads = [UploadStep(5.0, fails=True)]
        change = event("add_target", target=ADD)
        broker.send(change)
        await until(lambda: len(vehicle.called("upload")) == 2)
        vehicle._set_mode("posctl")  # a pilot's switch on the RC
        reply = await broker.reply(str(change["id"]), timeout=2.0)
        assert reply["result"] == "failed" and "superseded by pilot has control" in reply["reason"]
        assert agent.authority.pilot_has_control and not vehicle.called("hold")


async def test_every_event_with_a_readable_id_is_answered_on_events_reply_whatever_else_it_breaks(
        tmp_path: Path) -> None:
    """Issue 20: a payload whose id is a valid string but which breaks a limit elsewhere (a 400-digit
    integer in a coordinate, nesting past 32 levels, an over-long list, broken JSON further on) was
    reported on ``errors`` without its id, and its sender waited for nothing. A seeded storm of them:
    each answered ``rejected`` under its id, naming the field or the limit; an id-less one goes to errors."""
    import random

    rng = random.Random(20)
    deep = lambda n: "[" * n + "]" * n  # noqa: E731
    shapes = [
        ('{{"v":1,"id":"{id}","type":"add_target","target":{{"id":"T","at":[{big},0],"task":"photo"}}}}',
         "number out of range"),
        ('{{"v":1,"id":"{id}","type":"add_no_fly_zone","zone":{{"id":"Z","polygon":{deep}}}}}', "nested deeper"),
        ('{{"v":1,"id":"{id}","type":"add_no_fly_zone","zone":{{"id":"Z","polygon":[{long}]}}}}', "polygon"),
        ('{{"v":1,"id":"{id}","type":"add_target","target":{{"id":"T","at":[1,2}}', "not JSON"),
        ('{{"v":1,"type":"pause","pad":{deep},"id":"{id}"}}', "nested deeper"),
    ]
    vehicle = FakeVehicle(in_air=True)
    async with flying_agent(tmp_path, vehicle) as (_agent, broker):
        sent: dict[str, str] = {}
        for k in range(40):
            shape, why = shapes[rng.randrange(len(shapes))]
            event_id = f"storm-{k}"
            text = shape.format(id=event_id, big="9" * 400, deep=deep(rng.randint(33, 60)),
                                long=",".join(["[0,0]"] * rng.randint(1001, 1500)))
            broker.inbound.put_nowait(text.encode())
            sent[event_id] = why
        broker.inbound.put_nowait(b'{"v":1,"type":"pause","pad":' + deep(40).encode() + b"}")  # no id at all
        for event_id, why in sent.items():
            reply = await broker.reply(event_id)
            assert reply["result"] == "rejected" and why in reply["reason"], (event_id, reply)
        await until(lambda: any(p.suffix == "errors" for p in broker.published))
        assert all(len(broker.replies(i)) == 1 for i in sent)


async def test_a_failed_restore_of_the_previous_mission_holds_and_plans_again(tmp_path: Path) -> None:
    """ArduPilot writes an upload in place: after a failed in-flight upload the previous mission is
    put back. When that restore fails too, the vehicle may hold a torn mission nobody planned; the
    shell used to swallow the failure (nothing logged, mission control never told). Now mission
    control hears it: the vehicle holds, a fresh plan is uploaded, and its confirmation flies on."""
    vehicle = FakeVehicle(dialect="ardupilot")
    async with flying_agent(tmp_path, vehicle, upload_retries=2) as (agent, broker):
        before = len(vehicle.called("upload"))
        vehicle.uploads = [UploadStep(0.05, fails=True)] * 3  # both attempts, then the restore
        change = event("add_target", target=ADD)
        broker.send(change)
        assert (await broker.reply(str(change["id"])))["result"] == "failed"
        await until(lambda: vehicle.called("hold"), timeout=5)
        await until(lambda: vehicle.called("resume"), timeout=5)  # the fresh plan confirmed: on it flies
        hold, resume = vehicle.called("hold")[0], vehicle.called("resume")[0]
        uploads = vehicle.called("upload")[before:]
        assert len(uploads) == 4 and hold.t < uploads[-1].t < resume.t  # 2 attempts, the restore, the new plan
        assert agent.control.restore_failures == 0 and not agent.paused


@pytest.mark.parametrize("refused", [False, True])
async def test_set_current_goes_to_the_vehicle_and_a_refusal_is_planned_around(tmp_path: Path, refused: bool) -> None:
    """SetCurrent (resume at the lead-in item ahead) reaches the vehicle port, in our numbering;
    refused, mission control hears SetCurrentFailed and plans again from where the vehicle is."""
    from umca.modules import mission_control as mc

    vehicle = FakeVehicle(dialect="ardupilot", set_current_refused=refused)
    async with flying_agent(tmp_path, vehicle) as (agent, _broker):
        before = len(vehicle.called("upload"))
        await agent._carry_out(mc.SetCurrent(2, agent.control.generation))
        assert [c.args for c in vehicle.called("set_current")] == [(2,)]
        if refused:
            await until(lambda: len(vehicle.called("upload")) > before, timeout=5)
        else:
            await asyncio.sleep(0.3)
            assert len(vehicle.called("upload")) == before
        await agent._carry_out(mc.SetCurrent(3, agent.control.generation - 1))  # an older plan's: ignored
        assert len(vehicle.called("set_current")) == 1


async def test_where_a_torn_transfer_goes_on_is_mission_controls_answer(tmp_path: Path,
                                                                        caplog: pytest.LogCaptureFixture) -> None:
    """ArduPilot flies on into an upload as soon as its transfer ends; where it goes on is decided
    then, by ``step`` (TransferEnded -> ResumeAt, logged), not by the shell. A stop done while the
    transfer ran is passed over: the vehicle is set past it, and the confirmation says so."""
    import dataclasses

    vehicle = FakeVehicle(dialect="ardupilot")
    async with flying_agent(tmp_path, vehicle) as (agent, broker):
        head: list[str] = []

        def first_stop_done() -> None:  # the vehicle does the plan's first stop while the transfer runs
            world, sending = agent.control.world, agent.control.sending
            assert world is not None and sending
            head.append(next(i.stop for i in sending if i.stop is not None))
            agent.control = dataclasses.replace(agent.control, world=world.with_done(frozenset(head)))

        vehicle.uploads = [UploadStep(0.05, during=first_stop_done)]
        before = len(vehicle.called("resume_at"))
        change = event("add_target", target=ADD)
        with caplog.at_level("INFO", logger=agent.log.name):
            broker.send(change)
            assert (await broker.reply(str(change["id"])))["result"] == "replanned"
        [sent] = vehicle.called("upload")[-1:]
        at = vehicle.called("resume_at")[before].args[0]
        resume = sent.args[1]
        assert head and at > resume, (head, at, resume)
        assert f"going on at item {at}, not {resume}" in caplog.text
        # The confirmation carried it in (Uploaded.resumed_at): mission control plans again without the stop.
        await until(lambda: f"(resumed at item {at}, past them)" in caplog.text, timeout=5)
