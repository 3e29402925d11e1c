"""``POST /grasp/visualize``: the image with its ranked grasps drawn on it, as PNG.

Takes the same body as ``POST /grasp`` (multipart or JSON, parsed by service/parsing.py, run by
the same engine with its admission control), for one prompt. With ``attention=true`` (query
parameter, a multipart field or the JSON body's `attention`) the picture is the model's prompt-conditioned attention over
the image as a heat map under the rectangles: the paper's mask-guided attention figure. Drawing
is service/draw.py. The answer's headers repeat the essentials (X-Grasp-Count, X-Found,
X-Presence) for clients that only keep the picture.
"""

from __future__ import annotations

import time
from typing import Any

from fastapi import APIRouter, Query, Request
from fastapi.responses import Response
from PIL import Image
from starlette.concurrency import run_in_threadpool

from service import draw
from service.admission import ticket_of
from service.engine import Engine, Outcome
from service.errors import GRASP_ERRORS, ApiError
from service.images import decode_image
from service.parsing import GraspQuery, parse_grasp_request
from service.settings import Settings

router = APIRouter(tags=["grasp"])

TRUE_WORDS = {"1", "true", "yes", "on"}
FALSE_WORDS = {"", "0", "false", "no", "off"}

DESCRIPTION = """\
The same inputs as `POST /grasp` (one prompt), answered with a PNG of the original image: the
ranked grasps drawn with their jaws (the fingers, thick) distinct from their opening edges
(thin), each labelled with its rank; rank 1 is highlighted (red jaws, yellow edges; others blue
jaws, cyan edges). The prompt and the presence are written in a caption bar.

`attention=true` (query parameter, a multipart field, or the JSON `attention` field) draws the model's attention over the
image for the prompt (the decoder's `attention` output, mapped through the same letterbox as
the grasps) as a dark-to-bright heat map under the rectangles; 422 `attention_unavailable` when
the model has no attention output.
"""

VISUALIZE_ERRORS: dict[int | str, dict[str, Any]] = {
    **GRASP_ERRORS,
    422: {
        **GRASP_ERRORS[422],
        "description": GRASP_ERRORS[422]["description"]
        + "; for visualize also: several prompts (one picture per prompt), "
        "attention_unavailable (the model has no attention output)",
    },
}


def _flag(name: str, value: str | None) -> bool:
    word = (value or "").strip().lower()
    if word in TRUE_WORDS:
        return True
    if word in FALSE_WORDS:
        return False
    raise ApiError(422, "validation_error", f"{name} must be true or false")


def render(query: GraspQuery, outcome: Outcome, settings: Settings, attention: bool) -> bytes:
    """The PNG for one prompt's outcome; runs in a worker thread (decoding and drawing are CPU)."""
    # The engine decoded and checked this image already; its Outcome does not keep the pixels.
    image: Image.Image = decode_image(
        query.image_bytes, settings.max_image_pixels, settings.max_image_side
    )
    result = outcome.results[0]
    if attention:
        attention_map = outcome.attention[0] if outcome.attention else None
        if attention_map is None:
            raise ApiError(
                422, "attention_unavailable", "this model does not output an attention map"
            )
        image = draw.overlay_attention(image, attention_map, outcome.letterbox)
    verdict = "found" if result.found else "not found"
    caption = f"{result.prompt}  ({verdict}, presence {result.presence:.2f})"
    return draw.to_png(draw.draw_grasps(image, result.grasps, caption=caption))


@router.post(
    "/grasp/visualize",
    summary="The ranked grasps (and optionally the attention) drawn on the image, as PNG",
    description=DESCRIPTION,
    response_class=Response,
    responses={
        200: {"content": {"image/png": {}}, "description": "the image with the grasps drawn"},
        **VISUALIZE_ERRORS,
    },
)
async def visualize_grasps(
    request: Request,
    attention: bool = Query(False, description="overlay the prompt's attention heat map"),
) -> Response:
    engine: Engine = request.app.state.engine
    started = request.scope.get("state", {}).get("started", time.perf_counter())
    query = await parse_grasp_request(request, engine.settings)
    if query.multi:
        raise ApiError(422, "validation_error", "visualize draws one prompt; send one `prompt`")
    with_attention = (
        attention or bool(query.attention) or _flag("attention", query.extras.get("attention"))
    )
    pipeline = engine.pipeline
    if with_attention and pipeline is not None and "attention" not in pipeline.decoder_output_names:
        # Refused before the model runs: no point spending a slot on it.
        raise ApiError(422, "attention_unavailable", "this model does not output an attention map")
    outcome = await engine.run(query, started, ticket_of(request.scope))
    png = await run_in_threadpool(render, query, outcome, engine.settings, with_attention)
    result = outcome.results[0]
    headers = {
        "X-Grasp-Count": str(len(result.grasps)),
        "X-Found": "true" if result.found else "false",
        "X-Presence": f"{result.presence:.4f}",
        "Cache-Control": "no-store",
    }
    return Response(png, media_type="image/png", headers=headers)
