"""Comments and docstrings speak of the code as it is: none names an issue, whose number means nothing to a reader
of the code (the history lives in commit messages and docs/)."""

from __future__ import annotations

import ast
import io
import re
import tokenize
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = ("gcs", "sim_bridge", "tests", "testbed", "bench")
ISSUE = re.compile(r"\bissues? #?[0-9]", re.IGNORECASE)


def prose(source: str) -> list[tuple[int, str]]:
    """(line, text) of every comment and docstring of a module."""
    found = [(t.start[0], t.string) for t in tokenize.generate_tokens(io.StringIO(source).readline)
             if t.type == tokenize.COMMENT]
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant) \
                    and isinstance(body[0].value.value, str):
                found.append((body[0].lineno, body[0].value.value))
    return found


def issue_numbers(source: str) -> list[tuple[int, str]]:
    return [(line, match.group()) for line, text in prose(source) for match in ISSUE.finditer(text)]


def test_the_checker_finds_an_issue_number_in_a_comment_and_a_docstring():
    word = "iss" + "ue"  # spelled apart, so that this file holds no such reference itself
    source = f'def f():\n    """Fixed in {word.title()} 12."""\n    return 1  # see {word} #3\nname = "{word} 4"\n'
    # the string that is no docstring is code, not prose
    assert issue_numbers(source) == [(3, f"{word} #3"), (2, f"{word.title()} 1")]


def test_no_comment_or_docstring_names_an_issue():
    found = [f"{path.relative_to(ROOT)}:{line}: {text}" for folder in FOLDERS
             for path in sorted((ROOT / folder).rglob("*.py")) for line, text in issue_numbers(path.read_text())]
    assert found == []
