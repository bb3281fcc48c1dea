"""The README stays true: every CLI command in its ```bash blocks parses with the CLI's own
parser (a renamed or removed flag fails here), and every relative link or image it names
exists in the repository. The commands are parsed, not run: their files need not exist. The
other documents' links exist too, and every picture in docs/images is named by one of them."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

from sb_mitsuba.cli import build_parser
from sb_mitsuba.errors import InputError

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"

#: How a README command may start, and how many words that prefix is.
PREFIXES = (("stylebrush",), ("python", "-m", "sb_mitsuba.cli"),
            (".venv/bin/python", "-m", "sb_mitsuba.cli"))


def bash_blocks(text: str) -> list[str]:
    """The bodies of the fenced ```bash blocks."""
    return re.findall(r"^```bash[ \t]*\n(.*?)^```", text, flags=re.M | re.S)


def cli_commands(text: str) -> list[tuple[str, list[str]]]:
    """``(command line, argv after the prefix)`` for each CLI command in the bash blocks,
    continuation lines (ending in ``\\``) joined, comments dropped."""
    found = []
    for block in bash_blocks(text):
        for line in re.sub(r"\\\n", " ", block).splitlines():
            words = shlex.split(line, comments=True)
            for prefix in PREFIXES:
                if tuple(words[:len(prefix)]) == prefix:
                    found.append((" ".join(line.split()), words[len(prefix):]))
                    break
    return found


def relative_links(text: str) -> list[str]:
    """Targets of Markdown links and images, and HTML src/href, that are paths in the repo."""
    targets = re.findall(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)", text)
    targets += re.findall(r"""(?:src|href)\s*=\s*["']([^"']+)["']""", text)
    paths = []
    for t in targets:
        if re.match(r"^[a-zA-Z][a-zA-Z0-9+.-]*:", t) or t.startswith(("#", "//")):
            continue  # a URL (https:, mailto:) or an anchor in the README itself
        paths.append(t.split("#", 1)[0].split("?", 1)[0])
    return [p for p in paths if p]


TEXT = README.read_text(encoding="utf-8")
COMMANDS = cli_commands(TEXT)


def test_readme_has_cli_commands():
    # Guards the extraction itself: a README with no recognised command would pass vacuously.
    names = {argv[0] for _, argv in COMMANDS if argv}
    assert len(COMMANDS) >= 8 and {"run", "eval", "guidance", "render", "batch"} <= names, \
        COMMANDS


@pytest.mark.parametrize("line,argv", COMMANDS, ids=[c for c, _ in COMMANDS])
def test_readme_command_parses(line, argv):
    parser = build_parser()
    try:
        parser.parse_args(argv)
    except InputError as e:
        pytest.fail(f"README command does not parse: {line}\n  {e}")
    except SystemExit as e:  # --help/--version: print and exit; not a README command
        pytest.fail(f"README command exits the parser ({e.code}): {line}")


def test_readme_links_exist():
    links = relative_links(TEXT)
    assert links, "no relative links found: the extraction is broken"
    missing = sorted({p for p in links if not (ROOT / p).exists()})
    assert not missing, f"README.md links to paths that do not exist: {missing}"


def test_bogus_flag_is_caught():
    # The check above relies on the parser refusing an unknown flag with InputError.
    with pytest.raises(InputError):
        build_parser().parse_args(["run", "scenes/spot/spot.xml", "--no-such-flag"])


DOCS = sorted([README, ROOT / "benchmarks" / "README.md", *(ROOT / "docs").rglob("*.md")])


def test_doc_links_exist():
    """Every relative link or image of the docs (README, docs/, docs/notes/) names a file that
    exists, relative to the document."""
    missing = sorted(f"{doc.relative_to(ROOT)}: {p}" for doc in DOCS
                     for p in relative_links(doc.read_text(encoding="utf-8"))
                     if not (doc.parent / p).exists())
    assert not missing, missing


def test_every_doc_picture_is_shown():
    """Every picture in docs/images is named by some document: none is left behind when the
    text that showed it goes."""
    text = "\n".join(doc.read_text(encoding="utf-8") for doc in DOCS)
    pictures = sorted(p.name for p in (ROOT / "docs" / "images").iterdir())
    assert pictures, "no pictures found"
    orphans = [name for name in pictures if name not in text]
    assert not orphans, orphans
