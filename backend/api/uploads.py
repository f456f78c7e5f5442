"""Log uploads and log names, for every route that takes one (replay, flight import): the raw file as the body.

A log name is a plain file name (no path, not hidden) ending in one of ``LOG_SUFFIXES``, optionally + ``.gz``.

An upload must be sent as ``Content-Type: application/octet-stream`` (415 otherwise): no plain HTML form can
send that, so no other site's page can upload without the browser asking the station first (CORS), which it
refuses. The body is streamed to a file; over the limit it is read to its end (so that the client gets the
answer, not a reset connection) but not kept, and the answer is a 413 problem naming the limit.
"""

from __future__ import annotations

import re
from pathlib import Path

from fastapi import HTTPException, Request

from backend.config import MIB

LOG_SUFFIXES = (".tlog", ".bin", ".ulg")
GZIP_SUFFIX = ".gz"
MAX_NAME = 255  # characters of a log name
UPLOAD_MEDIA_TYPE = "application/octet-stream"  # the only media type of an upload (not a "simple" one)


def _any_case(text: str) -> str:
    """A regex (ECMA-262 and Python alike: no inline flags) of ``text`` in any case."""
    return "".join(f"[{c.lower()}{c.upper()}]" if c.isalpha() else re.escape(c) for c in text)


LOG_NAME_PATTERN = (r"^(?!\.)(?![\s\S]*\.\.)[^/\\\u0000]+\.(?:" + "|".join(_any_case(s[1:]) for s in LOG_SUFFIXES)
                    + r")(?:" + _any_case(GZIP_SUFFIX) + r")?$")
"""What :func:`plain_log_name` and :func:`log_suffix` accept, for the API document (the handlers check it
themselves, with messages that say what is wrong)."""
LOG_NAME_SCHEMA = {"pattern": LOG_NAME_PATTERN}
UPLOAD_BODY = {"requestBody": {"required": True, "description": (
    "the raw log file, sent as application/octet-stream; at most WINGBEAT_MAX_UPLOAD_MB MiB (a 413 above)"),
    "content": {UPLOAD_MEDIA_TYPE: {"schema": {"type": "string", "format": "binary"}}}}}


def log_suffix(name: str) -> str | None:
    """The replayable extension of a file name as written (".tlog", ".BIN.gz", ...), or None."""
    lower = name.lower()
    inner = lower.removesuffix(GZIP_SUFFIX)
    for suffix in LOG_SUFFIXES:
        if inner.endswith(suffix) and len(inner) > len(suffix):
            return name[len(name) - len(lower) + len(inner) - len(suffix):]
    return None


def plain_log_name(name: str) -> str:
    """``name`` when it is a plain, visible file name (422 otherwise: no path, no "..")."""
    if "/" in name or "\\" in name or "\0" in name or ".." in name or name.startswith(".") or not name.strip():
        raise HTTPException(422, f"{name!r} is not a plain log file name (no path separators, no '..', "
                                 "not hidden)")
    return name


MAX_FILE_BYTES = 255  # of a file name (ext4, XFS, APFS, NTFS in UTF-16 units)
KEPT_ROOM = 40  # bytes left for what the station adds to a name (scratch prefixes, "-1", the library's hash)


def fitting_name(name: str, room: int = KEPT_ROOM) -> str:
    """``name`` (a log name), its stem shortened where its UTF-8 bytes and ``room`` more would not fit a file
    name: a 255-character name of any script is kept as a file (its suffix kept)."""
    suffix = log_suffix(name) or ""
    stem = name[:len(name) - len(suffix)]
    limit = MAX_FILE_BYTES - room - len(suffix.encode())
    while len(stem.encode()) > limit:
        stem = stem[:-1]
    return stem + suffix


def suffix_problem(name: str) -> str:
    """Why ``name`` is not a log name."""
    return (f"{name!r} is not a replayable log name: expected {', '.join(LOG_SUFFIXES)} (optionally "
            f"{GZIP_SUFFIX})")


def require_octet_stream(request: Request) -> None:
    """415 unless the request says its body is ``application/octet-stream``."""
    media_type = request.headers.get("content-type", "").partition(";")[0].strip().lower()
    if media_type != UPLOAD_MEDIA_TYPE:
        came = f"as {media_type}" if media_type else "without a content type"
        raise HTTPException(415, f"an upload must be sent as Content-Type: {UPLOAD_MEDIA_TYPE} (the raw file); "
                                 f"this one came {came}")


async def receive_upload(request: Request, part: Path, max_upload_mb: float) -> None:
    """Stream the body into ``part``; 413 (``part`` removed) once it passes ``max_upload_mb`` MiB, the rest of
    the body read and dropped."""
    limit = int(max_upload_mb * MIB)
    received = 0
    out = part.open("wb")
    try:
        async for chunk in request.stream():
            received += len(chunk)
            if out is not None and received > limit:
                out.close()
                part.unlink()
                out = None
            if out is not None:
                out.write(chunk)
    finally:
        if out is not None:
            out.close()
    if received > limit:
        raise HTTPException(413, f"the upload is {received} bytes, over the limit of {max_upload_mb:g} MiB "
                                 f"({limit} bytes, WINGBEAT_MAX_UPLOAD_MB); it was not kept")


__all__ = ["GZIP_SUFFIX", "LOG_NAME_PATTERN", "LOG_NAME_SCHEMA", "LOG_SUFFIXES", "MAX_NAME", "UPLOAD_BODY",
           "UPLOAD_MEDIA_TYPE", "fitting_name", "log_suffix", "plain_log_name", "receive_upload",
           "require_octet_stream", "suffix_problem"]
