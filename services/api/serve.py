"""``obik serve --model MODEL_DIR``: the gateway alone, with a model from disk, through uvicorn."""

from __future__ import annotations

import argparse

import uvicorn

from services.api.app import create_app
from services.api.gateway import ModelHolder
from services.api.settings import ApiSettings
from services.errors import CliError
from services.structure.model_codec import ModelError
from services.structure.store import ModelStore


def serve(args: argparse.Namespace) -> int:
    try:
        model = ModelStore(args.model).load()
    except ModelError as exc:
        raise CliError(str(exc)) from exc
    settings = ApiSettings(host=args.host, port=args.port)
    uvicorn.run(
        create_app(settings, ModelHolder(model, settings.max_streams, settings.stream_idle_s)),
        host=settings.host,
        port=settings.port,
        log_level="warning",
    )
    return 0
