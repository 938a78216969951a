"""``obik serve --model MODEL_DIR``: the gateway alone, with a model from disk, through uvicorn; its registry is
that directory's versions (a rollback switches its ``model.json``)."""

from __future__ import annotations

import argparse

import uvicorn

from services.api.app import create_app
from services.api.gateway import ModelHolder
from services.api.registry import LocalRegistry
from services.api.settings import ApiSettings
from services.errors import CliError
from services.structure.model_codec import ModelError
from services.structure.store import ModelStore


def serve(args: argparse.Namespace) -> int:
    settings = ApiSettings(host=args.host, port=args.port)
    store = ModelStore(args.model, keep=settings.max_versions)
    try:
        model = store.load()
    except ModelError as exc:
        raise CliError(str(exc)) from exc
    holder = ModelHolder(model, settings.max_streams, settings.stream_idle_s)
    uvicorn.run(
        create_app(settings, holder, registry=LocalRegistry(store, holder)),
        host=settings.host,
        port=settings.port,
        log_level="warning",
    )
    return 0
