"""Goal localization: the coarse 5-DoF search (``coarse``) and the fine 6-DoF solve (``fine``, ``stopper``,
``matching``). The types both stages and their callers share are in :mod:`iglnav_geo.localize.types`."""
from iglnav_geo.localize.types import CoarseResult, FineResult, GoalImage, PoseCandidate

__all__ = ["GoalImage", "PoseCandidate", "CoarseResult", "FineResult"]
