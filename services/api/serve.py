"""``obik serve --model MODEL_DIR``: the gateway alone, with a model from disk, through uvicorn."""

from __future__ import annotations

import argparse

import uvicorn

from services.api.app import create_app
from services.api.gateway import ModelHolder, read_references
from services.api.settings import ApiSettings
from services.errors import CliError
from services.structure.model import ModelError, load_model


def serve(args: argparse.Namespace) -> int:
    try:
        model = load_model(args.model)
    except ModelError as exc:
        raise CliError(str(exc)) from exc
    settings = ApiSettings(host=args.host, port=args.port)
    uvicorn.run(
        create_app(settings, ModelHolder(model, read_references(model, args.model))),
        host=settings.host,
        port=settings.port,
        log_level="warning",
    )
    return 0
