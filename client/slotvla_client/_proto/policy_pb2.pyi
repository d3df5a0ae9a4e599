from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class StartEpisodeRequest(_message.Message):
    __slots__ = ("instruction", "episode_id", "seed")
    INSTRUCTION_FIELD_NUMBER: _ClassVar[int]
    EPISODE_ID_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    instruction: str
    episode_id: str
    seed: int
    def __init__(self, instruction: _Optional[str] = ..., episode_id: _Optional[str] = ..., seed: _Optional[int] = ...) -> None: ...

class StartEpisodeResponse(_message.Message):
    __slots__ = ("episode_id", "seed", "model_info", "idle_ttl_s")
    EPISODE_ID_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    MODEL_INFO_FIELD_NUMBER: _ClassVar[int]
    IDLE_TTL_S_FIELD_NUMBER: _ClassVar[int]
    episode_id: str
    seed: int
    model_info: ModelInfo
    idle_ttl_s: float
    def __init__(self, episode_id: _Optional[str] = ..., seed: _Optional[int] = ..., model_info: _Optional[_Union[ModelInfo, _Mapping]] = ..., idle_ttl_s: _Optional[float] = ...) -> None: ...

class Image(_message.Message):
    __slots__ = ("camera", "encoding", "height", "width", "data")
    class Encoding(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
        __slots__ = ()
        ENCODING_UNSPECIFIED: _ClassVar[Image.Encoding]
        RAW_RGB8: _ClassVar[Image.Encoding]
        PNG: _ClassVar[Image.Encoding]
        JPEG: _ClassVar[Image.Encoding]
    ENCODING_UNSPECIFIED: Image.Encoding
    RAW_RGB8: Image.Encoding
    PNG: Image.Encoding
    JPEG: Image.Encoding
    CAMERA_FIELD_NUMBER: _ClassVar[int]
    ENCODING_FIELD_NUMBER: _ClassVar[int]
    HEIGHT_FIELD_NUMBER: _ClassVar[int]
    WIDTH_FIELD_NUMBER: _ClassVar[int]
    DATA_FIELD_NUMBER: _ClassVar[int]
    camera: str
    encoding: Image.Encoding
    height: int
    width: int
    data: bytes
    def __init__(self, camera: _Optional[str] = ..., encoding: _Optional[_Union[Image.Encoding, str]] = ..., height: _Optional[int] = ..., width: _Optional[int] = ..., data: _Optional[bytes] = ...) -> None: ...

class Observation(_message.Message):
    __slots__ = ("images", "proprio")
    IMAGES_FIELD_NUMBER: _ClassVar[int]
    PROPRIO_FIELD_NUMBER: _ClassVar[int]
    images: _containers.RepeatedCompositeFieldContainer[Image]
    proprio: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, images: _Optional[_Iterable[_Union[Image, _Mapping]]] = ..., proprio: _Optional[_Iterable[float]] = ...) -> None: ...

class ActRequest(_message.Message):
    __slots__ = ("episode_id", "step", "observation", "want_explanation")
    EPISODE_ID_FIELD_NUMBER: _ClassVar[int]
    STEP_FIELD_NUMBER: _ClassVar[int]
    OBSERVATION_FIELD_NUMBER: _ClassVar[int]
    WANT_EXPLANATION_FIELD_NUMBER: _ClassVar[int]
    episode_id: str
    step: int
    observation: Observation
    want_explanation: bool
    def __init__(self, episode_id: _Optional[str] = ..., step: _Optional[int] = ..., observation: _Optional[_Union[Observation, _Mapping]] = ..., want_explanation: _Optional[bool] = ...) -> None: ...

class ActResponse(_message.Message):
    __slots__ = ("episode_id", "step", "action", "replayed")
    EPISODE_ID_FIELD_NUMBER: _ClassVar[int]
    STEP_FIELD_NUMBER: _ClassVar[int]
    ACTION_FIELD_NUMBER: _ClassVar[int]
    REPLAYED_FIELD_NUMBER: _ClassVar[int]
    episode_id: str
    step: int
    action: Action
    replayed: bool
    def __init__(self, episode_id: _Optional[str] = ..., step: _Optional[int] = ..., action: _Optional[_Union[Action, _Mapping]] = ..., replayed: _Optional[bool] = ...) -> None: ...

class Action(_message.Message):
    __slots__ = ("values", "tokens", "timing", "explanation")
    VALUES_FIELD_NUMBER: _ClassVar[int]
    TOKENS_FIELD_NUMBER: _ClassVar[int]
    TIMING_FIELD_NUMBER: _ClassVar[int]
    EXPLANATION_FIELD_NUMBER: _ClassVar[int]
    values: _containers.RepeatedScalarFieldContainer[float]
    tokens: TokenCounts
    timing: Timing
    explanation: Explanation
    def __init__(self, values: _Optional[_Iterable[float]] = ..., tokens: _Optional[_Union[TokenCounts, _Mapping]] = ..., timing: _Optional[_Union[Timing, _Mapping]] = ..., explanation: _Optional[_Union[Explanation, _Mapping]] = ...) -> None: ...

class TokenCounts(_message.Message):
    __slots__ = ("object", "relation", "language", "dense", "total")
    OBJECT_FIELD_NUMBER: _ClassVar[int]
    RELATION_FIELD_NUMBER: _ClassVar[int]
    LANGUAGE_FIELD_NUMBER: _ClassVar[int]
    DENSE_FIELD_NUMBER: _ClassVar[int]
    TOTAL_FIELD_NUMBER: _ClassVar[int]
    object: int
    relation: int
    language: int
    dense: int
    total: int
    def __init__(self, object: _Optional[int] = ..., relation: _Optional[int] = ..., language: _Optional[int] = ..., dense: _Optional[int] = ..., total: _Optional[int] = ...) -> None: ...

class Timing(_message.Message):
    __slots__ = ("queue_ms", "inference_ms", "batch_size")
    QUEUE_MS_FIELD_NUMBER: _ClassVar[int]
    INFERENCE_MS_FIELD_NUMBER: _ClassVar[int]
    BATCH_SIZE_FIELD_NUMBER: _ClassVar[int]
    queue_ms: float
    inference_ms: float
    batch_size: int
    def __init__(self, queue_ms: _Optional[float] = ..., inference_ms: _Optional[float] = ..., batch_size: _Optional[int] = ...) -> None: ...

class Explanation(_message.Message):
    __slots__ = ("boxes", "objectness", "relevance", "kept")
    BOXES_FIELD_NUMBER: _ClassVar[int]
    OBJECTNESS_FIELD_NUMBER: _ClassVar[int]
    RELEVANCE_FIELD_NUMBER: _ClassVar[int]
    KEPT_FIELD_NUMBER: _ClassVar[int]
    boxes: _containers.RepeatedScalarFieldContainer[float]
    objectness: _containers.RepeatedScalarFieldContainer[float]
    relevance: _containers.RepeatedScalarFieldContainer[float]
    kept: _containers.RepeatedScalarFieldContainer[int]
    def __init__(self, boxes: _Optional[_Iterable[float]] = ..., objectness: _Optional[_Iterable[float]] = ..., relevance: _Optional[_Iterable[float]] = ..., kept: _Optional[_Iterable[int]] = ...) -> None: ...

class EndEpisodeRequest(_message.Message):
    __slots__ = ("episode_id",)
    EPISODE_ID_FIELD_NUMBER: _ClassVar[int]
    episode_id: str
    def __init__(self, episode_id: _Optional[str] = ...) -> None: ...

class EndEpisodeResponse(_message.Message):
    __slots__ = ("steps",)
    STEPS_FIELD_NUMBER: _ClassVar[int]
    steps: int
    def __init__(self, steps: _Optional[int] = ...) -> None: ...

class GetModelInfoRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class ModelInfo(_message.Message):
    __slots__ = ("variant", "preset", "cameras", "image_size", "proprio_dim", "proprio_meaning", "action_dim", "action_meaning", "object_tokens", "relation_tokens", "dense_tokens", "language_tokens_max", "visual_tokens_per_step", "gmacs_per_step", "gflops_per_step", "params", "checkpoint_digest", "max_batch", "max_episodes", "max_message_bytes", "idle_ttl_s", "device", "bases", "compute_dtype", "slots", "slot_filter", "slot_carryover")
    VARIANT_FIELD_NUMBER: _ClassVar[int]
    PRESET_FIELD_NUMBER: _ClassVar[int]
    CAMERAS_FIELD_NUMBER: _ClassVar[int]
    IMAGE_SIZE_FIELD_NUMBER: _ClassVar[int]
    PROPRIO_DIM_FIELD_NUMBER: _ClassVar[int]
    PROPRIO_MEANING_FIELD_NUMBER: _ClassVar[int]
    ACTION_DIM_FIELD_NUMBER: _ClassVar[int]
    ACTION_MEANING_FIELD_NUMBER: _ClassVar[int]
    OBJECT_TOKENS_FIELD_NUMBER: _ClassVar[int]
    RELATION_TOKENS_FIELD_NUMBER: _ClassVar[int]
    DENSE_TOKENS_FIELD_NUMBER: _ClassVar[int]
    LANGUAGE_TOKENS_MAX_FIELD_NUMBER: _ClassVar[int]
    VISUAL_TOKENS_PER_STEP_FIELD_NUMBER: _ClassVar[int]
    GMACS_PER_STEP_FIELD_NUMBER: _ClassVar[int]
    GFLOPS_PER_STEP_FIELD_NUMBER: _ClassVar[int]
    PARAMS_FIELD_NUMBER: _ClassVar[int]
    CHECKPOINT_DIGEST_FIELD_NUMBER: _ClassVar[int]
    MAX_BATCH_FIELD_NUMBER: _ClassVar[int]
    MAX_EPISODES_FIELD_NUMBER: _ClassVar[int]
    MAX_MESSAGE_BYTES_FIELD_NUMBER: _ClassVar[int]
    IDLE_TTL_S_FIELD_NUMBER: _ClassVar[int]
    DEVICE_FIELD_NUMBER: _ClassVar[int]
    BASES_FIELD_NUMBER: _ClassVar[int]
    COMPUTE_DTYPE_FIELD_NUMBER: _ClassVar[int]
    SLOTS_FIELD_NUMBER: _ClassVar[int]
    SLOT_FILTER_FIELD_NUMBER: _ClassVar[int]
    SLOT_CARRYOVER_FIELD_NUMBER: _ClassVar[int]
    variant: str
    preset: str
    cameras: _containers.RepeatedScalarFieldContainer[str]
    image_size: int
    proprio_dim: int
    proprio_meaning: str
    action_dim: int
    action_meaning: str
    object_tokens: int
    relation_tokens: int
    dense_tokens: int
    language_tokens_max: int
    visual_tokens_per_step: int
    gmacs_per_step: float
    gflops_per_step: float
    params: int
    checkpoint_digest: str
    max_batch: int
    max_episodes: int
    max_message_bytes: int
    idle_ttl_s: float
    device: str
    bases: _containers.RepeatedCompositeFieldContainer[BaseModel]
    compute_dtype: str
    slots: int
    slot_filter: bool
    slot_carryover: bool
    def __init__(self, variant: _Optional[str] = ..., preset: _Optional[str] = ..., cameras: _Optional[_Iterable[str]] = ..., image_size: _Optional[int] = ..., proprio_dim: _Optional[int] = ..., proprio_meaning: _Optional[str] = ..., action_dim: _Optional[int] = ..., action_meaning: _Optional[str] = ..., object_tokens: _Optional[int] = ..., relation_tokens: _Optional[int] = ..., dense_tokens: _Optional[int] = ..., language_tokens_max: _Optional[int] = ..., visual_tokens_per_step: _Optional[int] = ..., gmacs_per_step: _Optional[float] = ..., gflops_per_step: _Optional[float] = ..., params: _Optional[int] = ..., checkpoint_digest: _Optional[str] = ..., max_batch: _Optional[int] = ..., max_episodes: _Optional[int] = ..., max_message_bytes: _Optional[int] = ..., idle_ttl_s: _Optional[float] = ..., device: _Optional[str] = ..., bases: _Optional[_Iterable[_Union[BaseModel, _Mapping]]] = ..., compute_dtype: _Optional[str] = ..., slots: _Optional[int] = ..., slot_filter: _Optional[bool] = ..., slot_carryover: _Optional[bool] = ...) -> None: ...

class BaseModel(_message.Message):
    __slots__ = ("role", "path", "digest")
    ROLE_FIELD_NUMBER: _ClassVar[int]
    PATH_FIELD_NUMBER: _ClassVar[int]
    DIGEST_FIELD_NUMBER: _ClassVar[int]
    role: str
    path: str
    digest: str
    def __init__(self, role: _Optional[str] = ..., path: _Optional[str] = ..., digest: _Optional[str] = ...) -> None: ...
