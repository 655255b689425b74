"""A robot whose action's completion never comes abandons the action and goes on."""

from __future__ import annotations

from protocol.keys import Keys
from protocol.messages import ActionCommand, Demonstration, encode
from robot_agent.core import RobotAgent
from tests.fixtures.harness import MemorySession, memory_session


def _acting_on_a_lost_command(s: MemorySession) -> tuple[RobotAgent, list[ActionCommand]]:
    """Robot A answered and carrying out a command the world never hears of (the
    commands sent are collected instead)."""
    agent, keys = s.robots["A"].agent, Keys(s.scenario.session)
    send, commands = agent.out.send, []
    agent.out.send = lambda key, msg, **kw: (
        commands.append(msg) if key == keys.act("A") else send(key, msg, **kw)
    )
    assert s.run_until(lambda: agent.request is not None, 30)
    state = agent.request.state
    action = "Wait" if sum(state[:3]) == 0 else "SortLeft"
    demo = Demonstration("d-1", "request", action, agent.request.request_id, 0, agent.now)
    agent.handle(keys.demo("A"), encode(demo, "hub", 1, agent.now))
    assert agent.acting is not None and [c.action for c in commands] == [action]
    return agent, commands


def test_an_action_whose_completion_never_comes_is_abandoned_after_action_timeout(tmp_path):
    """The world never hears of the command (lost): after ``action_timeout`` simulated
    seconds the robot ends the action as not done and decides afresh."""
    s = memory_session(tmp_path, with_hub=False)
    try:
        agent, _ = _acting_on_a_lost_command(s)
        sent_at = agent.now
        timeout = s.scenario.robot("A").action_timeout
        assert s.run_until(lambda: agent.acting is None, sent_at + timeout + 5)
        assert agent.now - sent_at > timeout  # not before the timeout
        assert agent.n_lost_actions == 1
        # and it goes on: the next decision is taken (an action or a new request)
        assert s.run_until(lambda: agent.acting is not None or agent.request is not None, 90)
    finally:
        s.close()


def test_a_robot_decides_on_the_returned_worlds_first_observation_not_the_old_one(tmp_path):
    """The world comes back while an action runs: the robot abandons the action and takes
    its next decision on the next observation, not on the newest one it had (the old
    world's, taken after the action began). Deciding at once sent a command on the dead
    world's reading before the new world had published anything."""
    s = memory_session(tmp_path, with_hub=False)
    try:
        agent, commands = _acting_on_a_lost_command(s)
        # the old world kept observing after the command was sent
        assert s.run_until(lambda: agent.state_seq > agent.acting.obs_seq, 5)
        decision = agent.last_decision
        agent.on_world_back()
        assert agent.acting is None and agent.request is None
        assert len(commands) == 1 and agent.last_decision is decision  # nothing decided
        seq = agent.state_seq
        assert s.run_until(lambda: agent.state_seq > seq, 5)
        assert agent.last_decision is not decision  # decided on the new observation
    finally:
        s.close()
