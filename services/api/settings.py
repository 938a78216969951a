import os
import socket
from pathlib import Path
from typing import Literal

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from shared import topics
from shared.messages import check_name


class ApiSettings(BaseSettings):
    """Settings of the HTTP gateway, from ``API_*`` environment variables."""

    model_config = SettingsConfigDict(env_prefix="API_", frozen=True)

    log_level: str = "INFO"
    host: str = "127.0.0.1"
    port: int = 8000
    api_key: str | None = None  # when set, every /v1 endpoint needs "Authorization: Bearer <key>"
    max_body_bytes: int = 32 * 1024 * 1024
    max_file_bytes: int = 8 * 1024 * 1024
    max_in_flight: int = 8  # estimates running or waiting; beyond it requests get 503 instead of growing latency
    max_streams: int = 64  # clients' streams of image sets followed at once (a new one beyond: 429)
    stream_idle_s: float = 300.0  # a stream without an image set for this long is forgotten
    # The mechanisms served, by name (a JSON list). The first is the default mechanism: its keys are obik/model,
    # obik/joints, ... (its services' *_MECHANISM unset), its routes /v1/... and /v1/mechanisms/<name>/..., its
    # model in model_dir; each other's keys are obik/<name>/..., its routes /v1/mechanisms/<name>/..., its model in
    # model_dir/mechanisms/<name>.
    mechanisms: list[str] = ["default"]
    # Where uploaded image sets are estimated: "here", in the gateway's threads, or "bus", by the estimate workers
    # on the bus (``python -m services.api.worker``, configured by these same settings; README, "Estimate workers").
    estimate_workers: Literal["here", "bus"] = "here"
    worker_timeout_s: float = Field(default=30.0, gt=0)  # the longest an image set may take a worker
    worker_id: str = Field(
        default="", validate_default=True
    )  # an estimate worker's name on the bus (unique; default <host>-<pid>)
    worker_threads: int = Field(default=2, ge=1)  # image sets one estimate worker estimates at once
    live: bool = True  # estimate the live simulator's frame sets (obik/sim/live) and publish them on obik/joints
    model_dir: Path = Path(".obik/api-model")  # the model served, persisted so that a restart serves it without a bus
    max_versions: int = Field(default=20, ge=1)  # versions kept in model_dir (and obik serve's), the current besides
    registry_timeout_s: float = Field(default=5.0, gt=0)  # for the structure service's answer and the rollback's model
    # A learning run fails when the service of its stage says nothing for this long (seconds; "api": from the
    # request until the simulator's first word) or leaves the bus.
    run_timeouts_s: dict[str, float] = {"api": 30.0, "sim": 600.0, "tracker": 1800.0, "structure": 1800.0}

    @field_validator("mechanisms")
    @classmethod
    def _mechanisms(cls, names: list[str]) -> list[str]:
        if not names:
            raise ValueError("name at least one mechanism (the first is the default one)")
        for name in names:
            topics.check_mechanism(name)  # InvalidName, a ValueError, names the problem
        if len(set(names)) != len(names):
            raise ValueError(f"mechanisms named twice: {sorted({n for n in names if names.count(n) > 1})}")
        return names

    def keys(self, mechanism: str) -> topics.Keys:
        """The bus keys of ``mechanism``, one of :attr:`mechanisms`: the default one's are un-prefixed."""
        return topics.DEFAULT if mechanism == self.mechanisms[0] else topics.mechanism_keys(mechanism)

    def mechanism_dir(self, mechanism: str) -> Path:
        """Where the model of ``mechanism``, one of :attr:`mechanisms`, is persisted."""
        return self.model_dir if mechanism == self.mechanisms[0] else self.model_dir / "mechanisms" / mechanism

    @field_validator("worker_id")
    @classmethod
    def _worker_id(cls, name: str) -> str:
        return check_name("worker id", name or f"{socket.gethostname()[:40]}-{os.getpid()}")

    @field_validator("api_key")
    @classmethod
    def _empty_key_is_none(cls, key: str | None) -> str | None:
        return key or None  # API_API_KEY="" (compose passes the variable through, set or not) means no auth
