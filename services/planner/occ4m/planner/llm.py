"""Model backends: one request, one text answer. `GeminiModel` speaks the Gemini API through google-genai,
`OpenAIModel` the chat-completions API through the openai client (any OpenAI-compatible server).

Both SDKs are optional extras (`pip install occ4m-planner[gemini]` / `[openai]`), imported on first use.
Every failure (missing SDK or key, HTTP error, refusal, empty answer) is a `BackendError`.
"""

from __future__ import annotations

import base64
import json
import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from occ4m.planner.config import GeminiConfig, OpenAIConfig
from occ4m.planner.errors import BackendError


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


def _require(module: str, extra: str) -> Any:
    try:
        return __import__(module, fromlist=["_"])
    except ImportError:
        raise BackendError(
            f"the {extra} backend needs its SDK: pip install 'occ4m-planner[{extra}]'"
        ) from None


class GeminiModel:
    """Gemini through google-genai: `generateContent` with a JSON response schema (structured output)."""

    def __init__(self, config: GeminiConfig | None = None) -> None:
        self.config = config or GeminiConfig()
        self.name = f"gemini:{self.config.model}"
        self._client: Any = None

    def _get_client(self) -> Any:
        if self._client is None:
            genai = _require("google.genai", "gemini")
            types = _require("google.genai.types", "gemini")
            key = self.config.key()
            if not key:
                raise BackendError(
                    "the gemini backend needs an API key: set GEMINI_API_KEY (or GOOGLE_API_KEY)"
                )
            options = types.HttpOptions(
                base_url=self.config.base_url, timeout=int(self.config.timeout_s * 1000)
            )
            # vertexai=False: the Gemini API, whatever GOOGLE_GENAI_USE_VERTEXAI says
            self._client = genai.Client(vertexai=False, api_key=key, http_options=options)
        return self._client

    def generate(self, system: str, parts: Sequence[Part], schema: dict[str, Any] | None = None) -> str:
        client = self._get_client()
        types = _require("google.genai.types", "gemini")
        errors = _require("google.genai.errors", "gemini")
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


class OpenAIModel:
    """Any OpenAI-compatible server through the openai client: POST {base_url}/chat/completions."""

    def __init__(self, config: OpenAIConfig | None = None) -> None:
        self.config = config or OpenAIConfig()
        self.name = f"openai:{self.config.model}"
        self._client: Any = None

    def _get_client(self) -> Any:
        if self._client is None:
            openai = _require("openai", "openai")
            key = self.config.key()
            if not key and not self.config.base_url:
                raise BackendError(
                    "the openai backend needs OPENAI_API_KEY, or OPENAI_BASE_URL for a local server"
                )
            self._client = openai.OpenAI(
                api_key=key or "unused",  # local servers (Ollama, vLLM, llama.cpp) accept any key
                base_url=self.config.base_url,
                timeout=self.config.timeout_s,
                max_retries=0,
            )
        return self._client

    def generate(self, system: str, parts: Sequence[Part], schema: dict[str, Any] | None = None) -> str:
        client = self._get_client()
        openai = _require("openai", "openai")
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


def make_model(
    backend: str, gemini: GeminiConfig | None = None, openai: OpenAIConfig | None = None
) -> ChatModel:
    if backend == "gemini":
        return GeminiModel(gemini)
    if backend == "openai":
        return OpenAIModel(openai)
    raise BackendError(f"no model backend {backend!r}; the model backends are 'gemini' and 'openai'")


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
