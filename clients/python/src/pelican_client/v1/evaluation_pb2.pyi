from pelican_client.v1 import common_pb2 as _common_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class RunState(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    RUN_STATE_UNSPECIFIED: _ClassVar[RunState]
    RUN_STATE_PENDING: _ClassVar[RunState]
    RUN_STATE_RUNNING: _ClassVar[RunState]
    RUN_STATE_SUCCEEDED: _ClassVar[RunState]
    RUN_STATE_FAILED: _ClassVar[RunState]
    RUN_STATE_CANCELLED: _ClassVar[RunState]
RUN_STATE_UNSPECIFIED: RunState
RUN_STATE_PENDING: RunState
RUN_STATE_RUNNING: RunState
RUN_STATE_SUCCEEDED: RunState
RUN_STATE_FAILED: RunState
RUN_STATE_CANCELLED: RunState

class RankPoliciesRequest(_message.Message):
    __slots__ = ("policies", "bootstrap")
    POLICIES_FIELD_NUMBER: _ClassVar[int]
    BOOTSTRAP_FIELD_NUMBER: _ClassVar[int]
    policies: _containers.RepeatedCompositeFieldContainer[PolicyOutcomes]
    bootstrap: BootstrapOptions
    def __init__(self, policies: _Optional[_Iterable[_Union[PolicyOutcomes, _Mapping]]] = ..., bootstrap: _Optional[_Union[BootstrapOptions, _Mapping]] = ...) -> None: ...

class PolicyOutcomes(_message.Message):
    __slots__ = ("name", "estimated_success_rate", "reference_success_rate", "estimated_outcomes", "reference_outcomes")
    NAME_FIELD_NUMBER: _ClassVar[int]
    ESTIMATED_SUCCESS_RATE_FIELD_NUMBER: _ClassVar[int]
    REFERENCE_SUCCESS_RATE_FIELD_NUMBER: _ClassVar[int]
    ESTIMATED_OUTCOMES_FIELD_NUMBER: _ClassVar[int]
    REFERENCE_OUTCOMES_FIELD_NUMBER: _ClassVar[int]
    name: str
    estimated_success_rate: float
    reference_success_rate: float
    estimated_outcomes: _containers.RepeatedScalarFieldContainer[float]
    reference_outcomes: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, name: _Optional[str] = ..., estimated_success_rate: _Optional[float] = ..., reference_success_rate: _Optional[float] = ..., estimated_outcomes: _Optional[_Iterable[float]] = ..., reference_outcomes: _Optional[_Iterable[float]] = ...) -> None: ...

class BootstrapOptions(_message.Message):
    __slots__ = ("resamples", "confidence", "seed")
    RESAMPLES_FIELD_NUMBER: _ClassVar[int]
    CONFIDENCE_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    resamples: int
    confidence: float
    seed: int
    def __init__(self, resamples: _Optional[int] = ..., confidence: _Optional[float] = ..., seed: _Optional[int] = ...) -> None: ...

class RankPoliciesResponse(_message.Message):
    __slots__ = ("metrics", "policies")
    METRICS_FIELD_NUMBER: _ClassVar[int]
    POLICIES_FIELD_NUMBER: _ClassVar[int]
    metrics: RankingMetrics
    policies: _containers.RepeatedCompositeFieldContainer[PolicyRanking]
    def __init__(self, metrics: _Optional[_Union[RankingMetrics, _Mapping]] = ..., policies: _Optional[_Iterable[_Union[PolicyRanking, _Mapping]]] = ...) -> None: ...

class Correlation(_message.Message):
    __slots__ = ("value", "p_value")
    VALUE_FIELD_NUMBER: _ClassVar[int]
    P_VALUE_FIELD_NUMBER: _ClassVar[int]
    value: float
    p_value: float
    def __init__(self, value: _Optional[float] = ..., p_value: _Optional[float] = ...) -> None: ...

class RankingMetrics(_message.Message):
    __slots__ = ("pearson", "spearman", "kendall", "mmrv", "mae_pp", "intervals")
    PEARSON_FIELD_NUMBER: _ClassVar[int]
    SPEARMAN_FIELD_NUMBER: _ClassVar[int]
    KENDALL_FIELD_NUMBER: _ClassVar[int]
    MMRV_FIELD_NUMBER: _ClassVar[int]
    MAE_PP_FIELD_NUMBER: _ClassVar[int]
    INTERVALS_FIELD_NUMBER: _ClassVar[int]
    pearson: Correlation
    spearman: Correlation
    kendall: Correlation
    mmrv: float
    mae_pp: float
    intervals: RankingIntervals
    def __init__(self, pearson: _Optional[_Union[Correlation, _Mapping]] = ..., spearman: _Optional[_Union[Correlation, _Mapping]] = ..., kendall: _Optional[_Union[Correlation, _Mapping]] = ..., mmrv: _Optional[float] = ..., mae_pp: _Optional[float] = ..., intervals: _Optional[_Union[RankingIntervals, _Mapping]] = ...) -> None: ...

class RankingIntervals(_message.Message):
    __slots__ = ("pearson", "spearman", "kendall", "mmrv", "mae_pp", "resamples", "confidence")
    PEARSON_FIELD_NUMBER: _ClassVar[int]
    SPEARMAN_FIELD_NUMBER: _ClassVar[int]
    KENDALL_FIELD_NUMBER: _ClassVar[int]
    MMRV_FIELD_NUMBER: _ClassVar[int]
    MAE_PP_FIELD_NUMBER: _ClassVar[int]
    RESAMPLES_FIELD_NUMBER: _ClassVar[int]
    CONFIDENCE_FIELD_NUMBER: _ClassVar[int]
    pearson: MetricInterval
    spearman: MetricInterval
    kendall: MetricInterval
    mmrv: MetricInterval
    mae_pp: MetricInterval
    resamples: int
    confidence: float
    def __init__(self, pearson: _Optional[_Union[MetricInterval, _Mapping]] = ..., spearman: _Optional[_Union[MetricInterval, _Mapping]] = ..., kendall: _Optional[_Union[MetricInterval, _Mapping]] = ..., mmrv: _Optional[_Union[MetricInterval, _Mapping]] = ..., mae_pp: _Optional[_Union[MetricInterval, _Mapping]] = ..., resamples: _Optional[int] = ..., confidence: _Optional[float] = ...) -> None: ...

class MetricInterval(_message.Message):
    __slots__ = ("interval", "defined_resamples")
    INTERVAL_FIELD_NUMBER: _ClassVar[int]
    DEFINED_RESAMPLES_FIELD_NUMBER: _ClassVar[int]
    interval: _common_pb2.Interval
    defined_resamples: int
    def __init__(self, interval: _Optional[_Union[_common_pb2.Interval, _Mapping]] = ..., defined_resamples: _Optional[int] = ...) -> None: ...

class PolicyRanking(_message.Message):
    __slots__ = ("name", "estimated_success_rate", "reference_success_rate", "estimated_rank", "reference_rank", "estimated_wilson")
    NAME_FIELD_NUMBER: _ClassVar[int]
    ESTIMATED_SUCCESS_RATE_FIELD_NUMBER: _ClassVar[int]
    REFERENCE_SUCCESS_RATE_FIELD_NUMBER: _ClassVar[int]
    ESTIMATED_RANK_FIELD_NUMBER: _ClassVar[int]
    REFERENCE_RANK_FIELD_NUMBER: _ClassVar[int]
    ESTIMATED_WILSON_FIELD_NUMBER: _ClassVar[int]
    name: str
    estimated_success_rate: float
    reference_success_rate: float
    estimated_rank: float
    reference_rank: float
    estimated_wilson: _common_pb2.Interval
    def __init__(self, name: _Optional[str] = ..., estimated_success_rate: _Optional[float] = ..., reference_success_rate: _Optional[float] = ..., estimated_rank: _Optional[float] = ..., reference_rank: _Optional[float] = ..., estimated_wilson: _Optional[_Union[_common_pb2.Interval, _Mapping]] = ...) -> None: ...

class StartEvaluationRequest(_message.Message):
    __slots__ = ("suite_name", "suite_toml", "resume_run_id")
    SUITE_NAME_FIELD_NUMBER: _ClassVar[int]
    SUITE_TOML_FIELD_NUMBER: _ClassVar[int]
    RESUME_RUN_ID_FIELD_NUMBER: _ClassVar[int]
    suite_name: str
    suite_toml: str
    resume_run_id: str
    def __init__(self, suite_name: _Optional[str] = ..., suite_toml: _Optional[str] = ..., resume_run_id: _Optional[str] = ...) -> None: ...

class StartEvaluationResponse(_message.Message):
    __slots__ = ("run_id",)
    RUN_ID_FIELD_NUMBER: _ClassVar[int]
    run_id: str
    def __init__(self, run_id: _Optional[str] = ...) -> None: ...

class GetEvaluationRequest(_message.Message):
    __slots__ = ("run_id",)
    RUN_ID_FIELD_NUMBER: _ClassVar[int]
    run_id: str
    def __init__(self, run_id: _Optional[str] = ...) -> None: ...

class WatchEvaluationRequest(_message.Message):
    __slots__ = ("run_id",)
    RUN_ID_FIELD_NUMBER: _ClassVar[int]
    run_id: str
    def __init__(self, run_id: _Optional[str] = ...) -> None: ...

class CancelEvaluationRequest(_message.Message):
    __slots__ = ("run_id",)
    RUN_ID_FIELD_NUMBER: _ClassVar[int]
    run_id: str
    def __init__(self, run_id: _Optional[str] = ...) -> None: ...

class EvaluationRun(_message.Message):
    __slots__ = ("run_id", "suite_name", "suite_sha256", "state", "completed", "total", "policies", "metrics", "ranking_unresolved", "gates", "error", "models", "pairwise")
    RUN_ID_FIELD_NUMBER: _ClassVar[int]
    SUITE_NAME_FIELD_NUMBER: _ClassVar[int]
    SUITE_SHA256_FIELD_NUMBER: _ClassVar[int]
    STATE_FIELD_NUMBER: _ClassVar[int]
    COMPLETED_FIELD_NUMBER: _ClassVar[int]
    TOTAL_FIELD_NUMBER: _ClassVar[int]
    POLICIES_FIELD_NUMBER: _ClassVar[int]
    METRICS_FIELD_NUMBER: _ClassVar[int]
    RANKING_UNRESOLVED_FIELD_NUMBER: _ClassVar[int]
    GATES_FIELD_NUMBER: _ClassVar[int]
    ERROR_FIELD_NUMBER: _ClassVar[int]
    MODELS_FIELD_NUMBER: _ClassVar[int]
    PAIRWISE_FIELD_NUMBER: _ClassVar[int]
    run_id: str
    suite_name: str
    suite_sha256: str
    state: RunState
    completed: int
    total: int
    policies: _containers.RepeatedCompositeFieldContainer[PolicyRanking]
    metrics: RankingMetrics
    ranking_unresolved: bool
    gates: _containers.RepeatedCompositeFieldContainer[GateResult]
    error: str
    models: _containers.RepeatedCompositeFieldContainer[_common_pb2.ModelVersion]
    pairwise: PairwiseRanking
    def __init__(self, run_id: _Optional[str] = ..., suite_name: _Optional[str] = ..., suite_sha256: _Optional[str] = ..., state: _Optional[_Union[RunState, str]] = ..., completed: _Optional[int] = ..., total: _Optional[int] = ..., policies: _Optional[_Iterable[_Union[PolicyRanking, _Mapping]]] = ..., metrics: _Optional[_Union[RankingMetrics, _Mapping]] = ..., ranking_unresolved: _Optional[bool] = ..., gates: _Optional[_Iterable[_Union[GateResult, _Mapping]]] = ..., error: _Optional[str] = ..., models: _Optional[_Iterable[_Union[_common_pb2.ModelVersion, _Mapping]]] = ..., pairwise: _Optional[_Union[PairwiseRanking, _Mapping]] = ...) -> None: ...

class PairwiseRanking(_message.Message):
    __slots__ = ("tie_margin", "confidence", "judgements", "decisive", "ties", "not_rankable", "davidson", "tie_parameter", "log_likelihood", "policies", "kendall_estimated", "kendall_reference")
    TIE_MARGIN_FIELD_NUMBER: _ClassVar[int]
    CONFIDENCE_FIELD_NUMBER: _ClassVar[int]
    JUDGEMENTS_FIELD_NUMBER: _ClassVar[int]
    DECISIVE_FIELD_NUMBER: _ClassVar[int]
    TIES_FIELD_NUMBER: _ClassVar[int]
    NOT_RANKABLE_FIELD_NUMBER: _ClassVar[int]
    DAVIDSON_FIELD_NUMBER: _ClassVar[int]
    TIE_PARAMETER_FIELD_NUMBER: _ClassVar[int]
    LOG_LIKELIHOOD_FIELD_NUMBER: _ClassVar[int]
    POLICIES_FIELD_NUMBER: _ClassVar[int]
    KENDALL_ESTIMATED_FIELD_NUMBER: _ClassVar[int]
    KENDALL_REFERENCE_FIELD_NUMBER: _ClassVar[int]
    tie_margin: float
    confidence: float
    judgements: int
    decisive: int
    ties: int
    not_rankable: str
    davidson: bool
    tie_parameter: float
    log_likelihood: float
    policies: _containers.RepeatedCompositeFieldContainer[PairwiseStrength]
    kendall_estimated: Correlation
    kendall_reference: Correlation
    def __init__(self, tie_margin: _Optional[float] = ..., confidence: _Optional[float] = ..., judgements: _Optional[int] = ..., decisive: _Optional[int] = ..., ties: _Optional[int] = ..., not_rankable: _Optional[str] = ..., davidson: _Optional[bool] = ..., tie_parameter: _Optional[float] = ..., log_likelihood: _Optional[float] = ..., policies: _Optional[_Iterable[_Union[PairwiseStrength, _Mapping]]] = ..., kendall_estimated: _Optional[_Union[Correlation, _Mapping]] = ..., kendall_reference: _Optional[_Union[Correlation, _Mapping]] = ...) -> None: ...

class PairwiseStrength(_message.Message):
    __slots__ = ("name", "log_strength", "standard_error", "interval", "rank", "best_rank", "worst_rank")
    NAME_FIELD_NUMBER: _ClassVar[int]
    LOG_STRENGTH_FIELD_NUMBER: _ClassVar[int]
    STANDARD_ERROR_FIELD_NUMBER: _ClassVar[int]
    INTERVAL_FIELD_NUMBER: _ClassVar[int]
    RANK_FIELD_NUMBER: _ClassVar[int]
    BEST_RANK_FIELD_NUMBER: _ClassVar[int]
    WORST_RANK_FIELD_NUMBER: _ClassVar[int]
    name: str
    log_strength: float
    standard_error: float
    interval: _common_pb2.Interval
    rank: int
    best_rank: int
    worst_rank: int
    def __init__(self, name: _Optional[str] = ..., log_strength: _Optional[float] = ..., standard_error: _Optional[float] = ..., interval: _Optional[_Union[_common_pb2.Interval, _Mapping]] = ..., rank: _Optional[int] = ..., best_rank: _Optional[int] = ..., worst_rank: _Optional[int] = ...) -> None: ...

class GateResult(_message.Message):
    __slots__ = ("name", "passed", "detail")
    NAME_FIELD_NUMBER: _ClassVar[int]
    PASSED_FIELD_NUMBER: _ClassVar[int]
    DETAIL_FIELD_NUMBER: _ClassVar[int]
    name: str
    passed: bool
    detail: str
    def __init__(self, name: _Optional[str] = ..., passed: _Optional[bool] = ..., detail: _Optional[str] = ...) -> None: ...
