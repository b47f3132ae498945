"""Python client of the pelican gRPC API (package ``pelican.v1``).

Module map:

- :mod:`pelican_client.client`: :class:`PelicanClient`, one method per RPC, deadlines on every
  call, health checks.
- :mod:`pelican_client.errors`: :class:`PelicanError` and one subclass per status code.
- :mod:`pelican_client.inputs`: typed inputs (:class:`Camera`, :class:`Checklist`, selection
  rules, :class:`Bootstrap`) and action chunks as messages.
- :mod:`pelican_client.images`: RGB8 arrays <-> ``Image`` / ``Video`` (raw or PNG).
- :mod:`pelican_client.request_builders`: request messages from numpy arrays, no network.
- :mod:`pelican_client.results`: dataclasses of the answers.
- :mod:`pelican_client.session`: :class:`Session`, an imagination session (open, step, close).
- :mod:`pelican_client.v1`: the grpcio stubs generated from ``proto/`` (``generate.py``).
"""

from pelican_client.client import SERVICES, PelicanClient, ServingStatus
from pelican_client.errors import (
    Cancelled,
    DeadlineExceeded,
    Internal,
    InvalidArgument,
    NotFound,
    PelicanError,
    ResourceExhausted,
    Unavailable,
    Unimplemented,
)
from pelican_client.inputs import (
    Bootstrap,
    Camera,
    Checklist,
    RegistryCamera,
    Softmax,
    TopK,
)
from pelican_client.results import (
    CandidateResult,
    Correlation,
    EvaluationRun,
    Interval,
    MetricInterval,
    PairwiseRanking,
    PairwiseStrength,
    PolicyRanking,
    RankingIntervals,
    RankingMetrics,
    RankingResult,
    RunState,
    Scores,
    ScoreResult,
    SelectionResult,
)
from pelican_client.session import (
    Session,
    SessionClosed,
    SessionLimits,
    SessionScores,
    SessionStep,
)

__version__ = "0.1.0"

__all__ = [
    "SERVICES",
    "PelicanClient",
    "ServingStatus",
    "PelicanError",
    "InvalidArgument",
    "NotFound",
    "Unimplemented",
    "Unavailable",
    "ResourceExhausted",
    "DeadlineExceeded",
    "Cancelled",
    "Internal",
    "Bootstrap",
    "Camera",
    "Checklist",
    "RegistryCamera",
    "Softmax",
    "TopK",
    "CandidateResult",
    "Correlation",
    "EvaluationRun",
    "Interval",
    "MetricInterval",
    "PairwiseRanking",
    "PairwiseStrength",
    "PolicyRanking",
    "RankingIntervals",
    "RankingMetrics",
    "RankingResult",
    "RunState",
    "Scores",
    "ScoreResult",
    "SelectionResult",
    "Session",
    "SessionClosed",
    "SessionLimits",
    "SessionScores",
    "SessionStep",
]
