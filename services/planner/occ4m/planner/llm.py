"""Model backends: one request, one text answer. `GeminiModel` speaks the Gemini API through google-genai,
`OpenAIModel` the chat-completions API through the openai client (any OpenAI-compatible server).

A model class registers itself with `@register_model("name")`: `make_model("name", config)` builds it (the
FrameSamp baseline talks to it directly) and it is the planner backend "name" (`plan_with_model`: the goal
and the memory JSON in one prompt, the answer validated as a Plan).

Both SDKs are optional extras (`pip install occ4m-planner[gemini]` / `[openai]`), imported on first use.
Every failure (missing SDK or key, HTTP error, refusal, empty answer) is a `BackendError`.
"""

from __future__ import annotations

import base64
import importlib
import json
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol, Self, TypeVar

from occ4m.planner.config import GeminiConfig, OpenAIConfig, PlannerConfig
from occ4m.planner.errors import BackendError, PlanningError
from occ4m.planner.prompt import PLAN_RESPONSE_SCHEMA, SYSTEM_PROMPT, user_prompt, validate_plan
from occ4m.planner.registry import register_backend
from occ4m.queries import Places
from occ4m.schemas import MemorySnapshot, Plan


@dataclass(frozen=True)
class Image:
    """An encoded image sent to a multimodal model."""

    data: bytes
    mime_type: str = "image/png"


Part = str | Image


class ChatModel(Protocol):
    """A model that answers one system prompt and a sequence of text/image parts with text."""

    name: str

    def generate(self, system: str, parts: Sequence[Part], schema: dict[str, Any] | None = None) -> str: ...


class ModelClass(Protocol):
    """A ChatModel class that `register_model` can build from a PlannerConfig."""

    def from_config(self, config: PlannerConfig) -> ChatModel: ...


M = TypeVar("M", bound=ModelClass)

#: name -> how to build that model from a PlannerConfig; each is also a planner backend of the same name.
MODELS: dict[str, Callable[[PlannerConfig], ChatModel]] = {}


def register_model(name: str) -> Callable[[M], M]:
    """Class decorator: the ChatModel `name`, built by its `from_config`, and the planner backend `name`."""

    def add(cls: M) -> M:
        @register_backend(name)
        def backend(
            goal: str, snapshot: MemorySnapshot, *, places: Places | None, config: PlannerConfig
        ) -> Plan:
            return plan_with_model(goal, snapshot, cls.from_config(config), places=places, config=config)

        MODELS[name] = cls.from_config
        return cls

    return add


def make_model(name: str, config: PlannerConfig | None = None) -> ChatModel:
    """The registered model `name`, with its section of `config` (default: `PlannerConfig()`)."""
    factory = MODELS.get(name)
    if factory is None:
        raise BackendError(f"no model backend {name!r}; the model backends are {', '.join(sorted(MODELS))}")
    return factory(config or PlannerConfig())


def plan_with_model(
    goal: str,
    snapshot: MemorySnapshot,
    model: ChatModel,
    *,
    places: Places | None = None,
    config: PlannerConfig | None = None,
) -> Plan:
    """One prompt (goal, memory JSON, places) to `model`; its answer validated as a Plan whose points are
    copied from memory or the places. `config.retries` re-asks after a malformed answer."""
    cfg = config or PlannerConfig()
    if not goal or not goal.strip():
        raise PlanningError("the goal is empty")
    prompt = user_prompt(goal, snapshot, places)
    failure: PlanningError | None = None
    for _ in range(cfg.retries + 1):
        try:
            text = model.generate(SYSTEM_PROMPT, [prompt], PLAN_RESPONSE_SCHEMA)
            data = parse_json(text, model.name)
            return validate_plan(
                data,
                snapshot,
                who=model.name,
                goal=goal,
                places=places,
                copy_tolerance_m=cfg.copy_tolerance_m,
            )
        except PlanningError as exc:
            failure = exc
    assert failure is not None
    if cfg.retries:
        raise BackendError(f"{failure} (after {cfg.retries + 1} attempts)") from failure
    raise failure


def _sdk(module: str, extra: str) -> Any:
    """An SDK module, imported on first use: google-genai and openai are optional heavy dependencies that
    only a host running that backend installs."""
    try:
        return importlib.import_module(module)
    except ImportError:
        raise BackendError(
            f"the {extra} backend needs its SDK: pip install 'occ4m-planner[{extra}]'"
        ) from None


class _ClientModel:
    """A ChatModel over an SDK client made on first use (`_connect`)."""

    def __init__(self, name: str) -> None:
        self.name = name
        self._client: Any = None

    def _connect(self) -> Any:
        raise NotImplementedError

    def _get_client(self) -> Any:
        if self._client is None:
            self._client = self._connect()
        return self._client


@register_model("gemini")
class GeminiModel(_ClientModel):
    """Gemini through google-genai: `generateContent` with a JSON response schema (structured output)."""

    def __init__(self, config: GeminiConfig | None = None) -> None:
        self.config = config or GeminiConfig()
        super().__init__(f"gemini:{self.config.model}")

    @classmethod
    def from_config(cls, config: PlannerConfig) -> Self:
        return cls(config.gemini)

    def _connect(self) -> Any:
        genai = _sdk("google.genai", "gemini")
        types = _sdk("google.genai.types", "gemini")
        key = self.config.key()
        if not key:
            raise BackendError("the gemini backend needs an API key: set GEMINI_API_KEY (or GOOGLE_API_KEY)")
        options = types.HttpOptions(base_url=self.config.base_url, timeout=int(self.config.timeout_s * 1000))
        # vertexai=False: the Gemini API, whatever GOOGLE_GENAI_USE_VERTEXAI says
        return genai.Client(vertexai=False, api_key=key, http_options=options)

    def generate(self, system: str, parts: Sequence[Part], schema: dict[str, Any] | None = None) -> str:
        client = self._get_client()
        types = _sdk("google.genai.types", "gemini")
        errors = _sdk("google.genai.errors", "gemini")
        contents = [
            types.Part.from_bytes(data=p.data, mime_type=p.mime_type)
            if isinstance(p, Image)
            else types.Part.from_text(text=p)
            for p in parts
        ]
        config = types.GenerateContentConfig(
            system_instruction=system,
            temperature=self.config.temperature,
            response_mime_type="application/json",
            response_json_schema=schema,
        )
        try:
            response = client.models.generate_content(
                model=self.config.model, contents=contents, config=config
            )
        except errors.APIError as exc:
            raise BackendError(
                f"gemini {self.config.model}: the API answered {exc.code}: {exc.message}"
            ) from exc
        except Exception as exc:  # transport errors (httpx), timeouts
            raise BackendError(f"gemini {self.config.model}: request failed: {exc}") from exc
        text = _gemini_text(response)
        if not text:
            reason = _finish_reason(response)
            raise BackendError(
                f"gemini {self.config.model} returned an empty answer (finish reason: {reason})"
            )
        return text


def _gemini_text(response: Any) -> str | None:
    try:
        return response.text
    except Exception:  # the SDK raises on some blocked answers
        return None


def _finish_reason(response: Any) -> str:
    try:
        return str(response.candidates[0].finish_reason)
    except Exception:
        feedback = getattr(response, "prompt_feedback", None)
        return str(getattr(feedback, "block_reason", None) or "no candidates")


@register_model("openai")
class OpenAIModel(_ClientModel):
    """Any OpenAI-compatible server through the openai client: POST {base_url}/chat/completions."""

    def __init__(self, config: OpenAIConfig | None = None) -> None:
        self.config = config or OpenAIConfig()
        super().__init__(f"openai:{self.config.model}")

    @classmethod
    def from_config(cls, config: PlannerConfig) -> Self:
        return cls(config.openai)

    def _connect(self) -> Any:
        openai = _sdk("openai", "openai")
        key = self.config.key()
        if not key and not self.config.base_url:
            raise BackendError(
                "the openai backend needs OPENAI_API_KEY, or OPENAI_BASE_URL for a local server"
            )
        return openai.OpenAI(
            api_key=key or "unused",  # local servers (Ollama, vLLM, llama.cpp) accept any key
            base_url=self.config.base_url,
            timeout=self.config.timeout_s,
            max_retries=0,
        )

    def generate(self, system: str, parts: Sequence[Part], schema: dict[str, Any] | None = None) -> str:
        client = self._get_client()
        openai = _sdk("openai", "openai")
        content: list[dict[str, Any]] = []
        for p in parts:
            if isinstance(p, Image):
                url = f"data:{p.mime_type};base64,{base64.b64encode(p.data).decode()}"
                content.append({"type": "image_url", "image_url": {"url": url}})
            else:
                content.append({"type": "text", "text": p})
        kwargs: dict[str, Any] = {}
        fmt = self.config.response_format
        if fmt == "json_schema" and schema is not None:
            kwargs["response_format"] = {
                "type": "json_schema",
                "json_schema": {"name": "answer", "schema": schema},
            }
        elif fmt == "json_object" or (fmt == "json_schema" and schema is None):
            kwargs["response_format"] = {"type": "json_object"}
        try:
            response = client.chat.completions.create(
                model=self.config.model,
                messages=[{"role": "system", "content": system}, {"role": "user", "content": content}],
                temperature=self.config.temperature,
                **kwargs,
            )
        except openai.APIStatusError as exc:
            raise BackendError(
                f"openai {self.config.model}: the server answered {exc.status_code}: {exc.message}"
            ) from exc
        except openai.APIError as exc:
            raise BackendError(f"openai {self.config.model}: request failed: {exc}") from exc
        choices = getattr(response, "choices", None) or []
        if not choices:
            raise BackendError(f"openai {self.config.model} returned no choices")
        message = choices[0].message
        refusal = getattr(message, "refusal", None)
        if refusal:
            raise BackendError(f"openai {self.config.model} refused: {refusal}")
        text = message.content
        if not text or not text.strip():
            raise BackendError(
                f"openai {self.config.model} returned an empty answer (finish reason: {choices[0].finish_reason})"
            )
        return str(text)


_FENCE = re.compile(r"^\s*```(?:json)?\s*(.*?)\s*```\s*$", re.DOTALL)


def parse_json(text: str, who: str) -> Any:
    """The JSON value of a model's answer (a ```json fence is tolerated); malformed -> BackendError."""
    m = _FENCE.match(text)
    body = m.group(1) if m else text.strip()
    if not body:
        raise BackendError(f"{who} returned an empty answer")
    try:
        return json.loads(body)
    except json.JSONDecodeError as exc:
        snippet = body if len(body) <= 200 else body[:200] + "..."
        raise BackendError(
            f"{who} answered malformed JSON ({exc.msg} at char {exc.pos}): {snippet!r}"
        ) from None
