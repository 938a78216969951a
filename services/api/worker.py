"""Composition root of an estimate worker (``python -m services.api.worker``): the api's estimating half, set by the
same ``API_*`` settings (``API_MECHANISMS``, ``API_MODEL_DIR``: its own, ``API_MAX_STREAMS``, ...) and
``API_WORKER_ID``, ``API_WORKER_THREADS``. For each mechanism it follows the models on ``obik/model`` (persisted in
its model directory, as the api does, so a restart serves them without the structure service) and answers the
gateway's image sets on ``obik/estimate/<worker>`` (:class:`~services.api.workers.EstimateWorker`). Present on
the bus as the service ``estimator-<worker>``."""

from __future__ import annotations

import sys
from functools import reduce

import zenoh

from services.api.bus import ModelFeed, persisted
from services.api.settings import ApiSettings
from services.api.workers import EstimateWorker
from shared.bus import BusSettings
from shared.service import Both, Closeable, Rejections, Stop, configure_logging, read_settings, run_service


def main() -> int:
    if (settings := read_settings("estimate worker", ApiSettings)) is None:
        return 2
    configure_logging(settings.log_level)
    served = [(settings.keys(name), *persisted(settings, name)) for name in settings.mechanisms]

    def start(session: zenoh.Session, stop: Stop) -> Closeable:
        rejections = Rejections()
        parts: list[Closeable] = []
        for keys, holder, store in served:
            parts.append(ModelFeed(session, holder, store, stop, rejections, keys))
            parts.append(
                EstimateWorker(
                    session,
                    settings.worker_id,
                    holder,
                    settings.max_file_bytes,
                    stop,
                    rejections,
                    keys,
                    settings.worker_threads,
                    settings.registry_timeout_s,
                )
            )
        return reduce(Both, parts)

    return run_service(f"estimator-{settings.worker_id}", BusSettings(), start)


if __name__ == "__main__":
    sys.exit(main())
