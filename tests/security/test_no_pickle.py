"""No pickle anywhere (docs/security.md): no source file in the package, its tools or its tests
imports pickle or calls a loader that unpickles. Checkpoints are safetensors + JSON."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SCANNED = ("exo_daemon", "firmware_sim", "scripts", "tests")
FORBIDDEN = {
    "pickle module": re.compile(r"^\s*(import|from)\s+(c?[Pp]ickle|_pickle|dill|cloudpickle|joblib)\b", re.M),
    "torch.load": re.compile(r"\btorch\s*\.\s*load\s*\("),
    "torch.save": re.compile(r"\btorch\s*\.\s*save\s*\("),
    "allow_pickle=True": re.compile(r"allow_pickle\s*=\s*True"),
    "pandas read_pickle/to_pickle": re.compile(r"\.(read|to)_pickle\s*\("),
    "shelve": re.compile(r"^\s*(import|from)\s+shelve\b", re.M),
    "copyreg/__reduce__ loaders": re.compile(r"\bpickle\s*\.\s*loads?\s*\("),
}


def _sources() -> list[Path]:
    files = [p for d in SCANNED if (ROOT / d).is_dir() for p in (ROOT / d).rglob("*.py")]
    return sorted(p for p in files if p.resolve() != Path(__file__).resolve())


def _offences(text: str) -> list[str]:
    return [name for name, rx in FORBIDDEN.items() if rx.search(text)]


def test_the_scanner_finds_what_it_is_meant_to() -> None:
    for bad in (
        "import pickle\n",
        "from cPickle import loads\n",
        "state = torch.load(path)\n",
        "torch.save(m.state_dict(), p)\n",
        "np.load(f, allow_pickle=True)\n",
        "  import joblib\n",
    ):
        assert _offences(bad), bad
    assert not _offences("np.load(f, allow_pickle=False)\nfrom safetensors.numpy import load\n")


def test_no_pickle_in_the_source_tree() -> None:
    sources = _sources()
    assert len(sources) > 20  # the scan really covers the tree
    found = {str(p.relative_to(ROOT)): o for p in sources if (o := _offences(p.read_text(errors="replace")))}
    assert found == {}, f"pickle-based (de)serialisation found: {found}"
