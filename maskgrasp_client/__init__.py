"""Python client for the maskgrasp grasp-detection service.

    from maskgrasp_client import GraspClient, GraspError
    with GraspClient("http://127.0.0.1:8000", api_key=None) as client:
        result = client.grasp("scene.jpg", "grab the scissors by the handle")

Needs only httpx, Pillow and numpy. `AsyncGraspClient` is the asyncio twin.
"""

from maskgrasp_client.client import (
    AsyncGraspClient,
    GraspClient,
    PreparedRequest,
    RetryPolicy,
    encode_image,
    error_from_response,
    prepare_grasp_request,
)
from maskgrasp_client.types import Grasp, GraspError, GraspResult, Point, Pose, PromptResult

__all__ = [
    "AsyncGraspClient",
    "Grasp",
    "GraspClient",
    "GraspError",
    "GraspResult",
    "Point",
    "Pose",
    "PreparedRequest",
    "PromptResult",
    "RetryPolicy",
    "encode_image",
    "error_from_response",
    "prepare_grasp_request",
]
