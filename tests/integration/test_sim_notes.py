"""What ``obik sim record`` says before it renders, the sim service says on the bus with its learning run's
status, so that ``obik demo --mjcf FILE`` shows it: a real Zenoh router on 127.0.0.1, the service in-process."""

import pytest

from services.sim.service import SimService
from services.sim.settings import SimSettings
from shared.bus import BusSettings, open_session
from shared.messages import LearnRequest
from shared.runs import RunFollower, request_run
from tests.conftest import free_port
from tests.unit.sim.test_cli import SMALL_TIP

pytestmark = pytest.mark.integration


def test_a_learning_run_says_which_links_the_images_show_small(tmp_path):
    mjcf = tmp_path / "tip.xml"
    mjcf.write_text(SMALL_TIP)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with open_session(BusSettings(mode="router", connect=[], listen=[endpoint])) as router:
        service = SimService(router, SimSettings(mjcf=mjcf))
        try:
            with open_session(BusSettings(connect=[endpoint])) as client, RunFollower(client) as follower:
                assert request_run(client, LearnRequest(run_id="tip", frames=4, static_frames=0)) is None
                said = []
                for status in follower.events("tip", 120):
                    said.append(status.message)
                    if status.service == "sim" and status.state != "running":
                        break
        finally:
            service.close()
    assert status.state == "done", said
    small = [m for m in said if "px in any camera's view" in m]
    assert len(small) == 1 and small[0].startswith("link tip shows at most "), said
