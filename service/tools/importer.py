"""``mdssb import``: a folder of recordings and a metadata file, into the library.

The format, with examples and every error, is in docs/import.md (``mdssb import
--help`` has a summary; examples/recordings is a sample folder). The metadata file
(``metadata.csv`` in the folder, else ``metadata.json``, unless another is named) has
one row per recording: ``file`` (the CSV's name, relative to the folder), ``tooth``,
``operator``, ``operator_level`` and ``successful`` (true/false), and optionally
``specimen``, ``notes`` and ``tooth_frame`` (JSON: ``{"position": [..], "quaternion":
[w, x, y, z]}``). A ``.json`` metadata file holds a list of such objects instead.

A recording is a CSV file, or a rosbag2 recording (docs/ros2.md): a bag folder or an
``.mcap`` file, whose row may name ``pose_topic``, ``wrench_topic`` and ``frame_id``
(``--pose-topic`` and the others give them for every row that does not). A bag is read
here (`service.ingest.parse_bag`) and its samples on the pose's clock are uploaded as
an npz, so a bag in SQLite storage is imported as an MCAP one is.

Every row and every recording is checked, with the service's own rules, before the
first upload, so a folder with one bad file stores nothing and the report names every
problem at once: a line for each problem of each file (its metadata's and its
recording's, as the service would name them). Then the service is asked once whether
it is there, so a stopped one is one line at once. Each upload carries an
``Idempotency-Key`` made from the file's name, bytes and metadata: running the same
import again (after an interruption, say) stores nothing twice, and says which files
were new and which already stored; a recording deleted since is stored again.
"""

from __future__ import annotations

import csv
import hashlib
import json
import sys
from dataclasses import dataclass
from pathlib import Path

from service.ingest import (
    ROS_OPTIONS,
    Upload,
    UploadError,
    metadata_fields,
    parse_bag,
    parse_csv,
)

METADATA_FILES = ("metadata.csv", "metadata.json")


@dataclass(frozen=True)
class Planned:
    """One recording to upload: its file, its checked metadata and its idempotency key;
    for a bag, what was read from it."""

    path: Path
    metadata: dict
    key: str
    bag: Upload | None = None


def is_bag(path: Path) -> bool:
    """Whether ``path`` names a rosbag2 recording (a folder, or an ``.mcap`` file)."""
    return path.is_dir() or path.suffix.lower() == ".mcap"


def find_metadata(folder: Path, metadata: str | None) -> Path:
    """The metadata file: ``metadata`` (as given, else relative to the folder), or the
    first of `METADATA_FILES` in the folder."""
    if metadata is not None:
        path = Path(metadata)
        return path if path.is_absolute() or path.exists() else folder / path
    for name in METADATA_FILES:
        if (folder / name).exists():
            return folder / name
    raise ValueError(f"{folder}: no {' or '.join(METADATA_FILES)}; name one with --metadata")


def read_metadata(path: Path) -> list[tuple[str, dict]]:
    """(where, row) per recording; ``where`` names the line or item for error messages."""
    if path.suffix.lower() == ".json":
        try:
            items = json.loads(path.read_text(encoding="utf-8"))
        except ValueError as e:  # not JSON, or not UTF-8
            raise ValueError(f"{path.name}: not a JSON file ({e})") from None
        if not isinstance(items, list) or not all(isinstance(i, dict) for i in items):
            raise ValueError(f"{path.name}: expected a JSON list of objects, one per recording")
        # null means "not given", as an empty cell does in the CSV form.
        return [(f"{path.name}[{k}]", {key: _text(v) for key, v in item.items()
                                       if v is not None})
                for k, item in enumerate(items)]
    try:
        with path.open(newline="", encoding="utf-8-sig") as f:
            reader = csv.DictReader(f)
            # Line 1 is the header, so the first recording is on line 2.
            return [(f"{path.name} line {k}", {key: value for key, value in row.items()
                                               if key is not None and value not in (None, "")})
                    for k, row in enumerate(reader, start=2)]
    except UnicodeDecodeError as e:
        raise ValueError(f"{path.name}: not UTF-8 text ({e.reason} at byte {e.start}); "
                         "save it as CSV UTF-8") from None


def _text(value) -> str:
    """JSON metadata as the query-string text the service's checks take."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, dict | list):
        return json.dumps(value)
    return str(value)


def _checked(path: Path, row: dict) -> tuple[bytes | Upload | None,
                                             list[tuple[str, str]], str | None]:
    """The recording's bytes (a bag: what was read from it), every ``(field, detail)``
    problem of its metadata and its recording as the service names them, and why the
    file cannot be read (None: it can; its metadata is then checked alone)."""
    if is_bag(path):
        try:
            return parse_bag(path, row), [], None
        except UploadError as e:
            return None, e.errors, None
    try:
        body, unreadable = path.read_bytes(), None
    except OSError as e:
        body, unreadable = None, e.strerror
    try:
        if body is None:
            metadata_fields(row, from_query=True)
        else:
            parse_csv(body, row)  # the metadata too
    except UploadError as e:
        return body, e.errors, unreadable
    return body, [], unreadable


def plan(folder: Path, metadata: str | None = None, ros: dict | None = None
         ) -> tuple[list[Planned], list[str]]:
    """Check everything; the uploads to make, or the problems (then upload nothing).
    ``ros``: the `ROS_OPTIONS` of every bag whose row does not give them."""
    folder = Path(folder)
    if not folder.is_dir():
        return [], [f"{folder}: not a folder"]
    try:
        source = find_metadata(folder, metadata)
        rows = read_metadata(source)
    except OSError as e:
        return [], [f"{e.filename or metadata}: {e.strerror or e}"]
    except ValueError as e:  # UnicodeDecodeError of a CSV file too
        return [], [str(e)]
    planned, problems, seen = [], [], set()
    for where, row in rows:
        name = row.pop("file", None)
        if not name:
            problems.append(f"{where}: file: missing (the recording's CSV, relative to "
                            "the folder)")
            continue
        path = (folder / name).resolve()
        if path in seen:
            problems.append(f"{where}: file: {name} is listed twice")
            continue
        seen.add(path)
        if isinstance(row.get("successful"), str):
            # Spreadsheets and pandas write True/FALSE; the service's form is lower case.
            row["successful"] = row["successful"].strip().lower()
        bag = path.exists() and is_bag(path)
        if bag:
            row = {**{k: v for k, v in (ros or {}).items() if v}, **row}
        body, found, unreadable = _checked(path, row)
        problems += [f"{where} ({name}): {field}: {detail}" for field, detail in found]
        if unreadable is not None:
            problems.append(f"{where}: file: {name}: {unreadable}")
        if found or unreadable is not None:
            continue
        meta = metadata_fields({k: v for k, v in row.items() if k not in ROS_OPTIONS},
                               from_query=True)
        # The name too: two files with equal bytes and metadata are two recordings. A
        # bag by the samples read from it: what is stored, whatever its storage.
        content = b"".join(a.tobytes() for a in body.arrays().values()) if bag else body
        digest = hashlib.sha256(b"\0".join([name.encode(), content, json.dumps(
            meta, sort_keys=True).encode()])).hexdigest()
        planned.append(Planned(path, meta, f"mdssb-import-{digest[:48]}",
                               body if bag else None))
    if not rows:
        problems.append(f"{source.name}: lists no recording")
    return planned, problems


#: What a client command says when nothing answers at its ``--url``.
UNREACHABLE = ('cannot reach the service at {url}: is "mdssb serve" running there? '
               "(set --url or MDSSB_URL)")


def unreachable(url: str, token: str | None = None, timeout: float = 5.0) -> str | None:
    """None when something answers HTTP at ``url``; else the one line to print.

    One ``GET /healthz`` without retries: a refused connection (no service there) is
    known at once, where an upload would be retried with backoff first (the SDK's
    `ConnectionFailed` after every attempt)."""
    import httpx
    from mdssb_client import Client, ConnectionFailed, MDSSBError

    try:
        with Client(url, token=token, timeout=timeout, retries=0) as probe:
            probe.health()
    except ConnectionFailed as e:
        return _unreachable(url, e)
    except MDSSBError:
        return None  # it answered: whatever is wrong, the requests themselves will say
    except httpx.InvalidURL as e:
        return f"--url {url!r} is not a URL ({e}; set --url or MDSSB_URL)"
    return None


def _unreachable(url: str, error) -> str:
    """The line for a `ConnectionFailed`: no connection (nothing listens there, an
    unknown host), or a connection that broke or timed out (a service in trouble)."""
    import httpx

    if isinstance(error.__cause__, httpx.ConnectError | httpx.ConnectTimeout):
        return UNREACHABLE.format(url=url)
    if isinstance(error.__cause__, httpx.UnsupportedProtocol):
        return f"--url {url!r} is not an http:// or https:// URL (set --url or MDSSB_URL)"
    cause = error.__cause__ or error
    return f"the service at {url} did not answer ({type(cause).__name__}: {cause})"


def run(args) -> int:
    """``mdssb import FOLDER``: check every recording, then upload them all.

    Exit code 0 when every recording is stored (now, or by an earlier run); 1 when a
    file has a problem (nothing is uploaded), the service refused one, or the service
    cannot be reached (then it stops at once)."""
    from mdssb_client import Client, ConnectionFailed, MDSSBError

    if args.list_topics:
        return list_topics(Path(args.folder))
    planned, problems = plan(Path(args.folder), args.metadata,
                             {"pose_topic": args.pose_topic,
                              "wrench_topic": args.wrench_topic, "frame_id": args.frame_id})
    if problems:
        print(f"mdssb import: nothing was uploaded; {len(problems)} problem(s):",
              file=sys.stderr)
        for problem in problems:
            print(f"  {problem}", file=sys.stderr)
        return 1
    problem = unreachable(args.url, args.token)
    if problem:
        print(f"mdssb import: nothing was uploaded; {problem}", file=sys.stderr)
        return 1
    new = old = failed = 0
    with Client(args.url, token=args.token) as client:
        for k, item in enumerate(planned):
            meta = {key: v for key, v in item.metadata.items() if v is not None}
            try:
                if item.bag is None:
                    stored = client.upload_csv(item.path, idempotency_key=item.key, **meta)
                else:
                    stored = client.upload_extraction(idempotency_key=item.key, format="npz",
                                                      **meta, **item.bag.arrays())
            except ConnectionFailed as e:  # the service went away: the rest would too
                print(f"  {item.path.name}: not stored", file=sys.stderr)
                print(f"mdssb import: stopped after {k} of {len(planned)} recordings "
                      f"({new} new, {old} already stored); {_unreachable(args.url, e)}",
                      file=sys.stderr)
                return 1
            except MDSSBError as e:
                failed += 1
                print(f"  {item.path.name}: refused: {e}", file=sys.stderr)
                continue
            seen = stored.replayed  # its key had stored it before
            old, new = old + seen, new + (not seen)
            print(f"  {item.path.name}: {'already stored' if seen else 'stored'} as "
                  f"{stored.id} (tooth {stored.tooth}, {stored.n_samples} samples, "
                  f"{stored.duration_s:.1f} s)", flush=True)
    print(f"mdssb import: {len(planned)} recordings: {new} new, {old} already stored"
          + (f", {failed} refused" if failed else ""))
    return 1 if failed else 0


def list_topics(path: Path) -> int:
    """``mdssb import --list-topics BAG``: a bag's topics, their types and counts."""
    from service.ingest.rosbag_reader import POSE_TYPES, WRENCH_TYPES, topics

    try:
        found = topics(path)
    except UploadError as e:
        print(f"mdssb import: {e.detail}", file=sys.stderr)
        return 1
    kinds = {**dict.fromkeys(POSE_TYPES, "pose"), **dict.fromkeys(WRENCH_TYPES, "wrench")}
    width = max((len(t.name) for t in found), default=5)
    for t in found:
        kind = kinds.get(t.msgtype)
        print(f"{t.name:<{width}}  {t.msgtype}  {t.count} messages"
              + (f"  (a {kind}: --{kind}-topic)" if kind else ""))
    if not found:
        print(f"{path}: no topics")
    return 0
