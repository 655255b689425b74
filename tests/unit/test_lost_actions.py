"""A robot whose action's completion never comes abandons the action and goes on."""

from __future__ import annotations

from protocol.keys import Keys
from protocol.messages import Demonstration, encode
from tests.fixtures.harness import memory_session


def test_an_action_whose_completion_never_comes_is_abandoned_after_action_timeout(tmp_path):
    """The world never hears of the command (lost): after ``action_timeout`` simulated
    seconds the robot ends the action as not done and decides afresh."""
    s = memory_session(tmp_path, with_hub=False)
    agent, keys = s.robots["A"].agent, Keys(s.scenario.session)
    send = agent.out.send
    agent.out.send = lambda key, msg, **kw: None if key == keys.act("A") else send(key, msg, **kw)
    try:
        assert s.run_until(lambda: agent.request is not None, 30)
        state = agent.request.state
        action = "Wait" if sum(state[:3]) == 0 else "SortLeft"
        demo = Demonstration("d-1", "request", action, agent.request.request_id, 0, agent.now)
        agent.handle(keys.demo("A"), encode(demo, "hub", 1, agent.now))
        assert agent.acting is not None and agent.acting.action == action
        sent_at = agent.now
        timeout = s.scenario.robot("A").action_timeout
        assert s.run_until(lambda: agent.acting is None, sent_at + timeout + 5)
        assert agent.now - sent_at > timeout  # not before the timeout
        assert agent.n_lost_actions == 1
        # and it goes on: the next decision is taken (an action or a new request)
        assert s.run_until(lambda: agent.acting is not None or agent.request is not None, 90)
    finally:
        s.close()
