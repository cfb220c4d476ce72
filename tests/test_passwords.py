"""No output, error, report, task argument or runtime environment shows a store's password (issue 35,
item 3), with a real PostgreSQL server on 127.0.0.1: the password in the user part or the query string."""

import os

import pytest

from postgres_fixtures import postgres_server, postgres_url  # noqa: F401 - fixtures
from tarp_core.store import Store
from tarp_core.store.engine import display_url, without_password

from helpers import run_tarp


def in_query(url: str) -> tuple:
    """The fixture's URL with its password moved to `?password=` (as the issue's reproduction had it)."""
    from sqlalchemy.engine import make_url

    parsed = make_url(url)
    password = parsed.password
    return parsed._replace(password=None).render_as_string(hide_password=False) + f"?password={password}", password


def test_no_command_output_or_report_shows_the_password(postgres_url, tmp_path):  # noqa: F811
    url, password = in_query(postgres_url)
    with Store(url).run(kind="transfer", method="oracle", suite="dmc", task="run", seed=0,
                        config={"algo": "sac"}) as run:
        run.log(0, {"eval/return": 1.0})
        run.log(100, {"eval/return": 2.0})
    listed = run_tarp(tmp_path, "--db", url, "runs", "list", timeout=120)
    assert listed.returncode == 0, listed.stderr
    assert "runs in postgresql" in " ".join(listed.stdout.split())  # rich wraps a long URL
    assert password not in listed.stdout + listed.stderr
    report = run_tarp(tmp_path, "--db", url, "report", "--html", str(tmp_path / "page"), timeout=300)
    assert report.returncode == 0, report.stderr
    page = (tmp_path / "page" / "index.html").read_text()
    assert "store: postgresql" in page and password not in page
    wrong = postgres_url.replace(password, "not-the-" + password)
    refused = run_tarp(tmp_path, "--db", wrong, "runs", "list", timeout=120)
    assert refused.returncode == 2 and "not-the-" not in refused.stderr and password not in refused.stderr


@pytest.mark.parametrize("url, says", [("postgresql://tarp:S3CRET@127.0.0.1:notaport/db", "port is not a number"),
                                       ("mysql+nosuchdriver://tarp:S3CRET@127.0.0.1/db", "bad store URL"),
                                       ("postgresql://tarp@127.0.0.1:1/db?password=S3CRET", "cannot open store")])
def test_a_bad_url_is_refused_without_echoing_its_password(tmp_path, url, says):
    refused = run_tarp(tmp_path, "--db", url, "runs", "list", timeout=120)
    assert refused.returncode == 2 and says in refused.stderr, refused.stderr
    assert "S3CRET" not in refused.stderr + refused.stdout and "Traceback" not in refused.stderr


def test_workers_get_the_url_without_the_password_and_connect_through_pgpassword(postgres_url, monkeypatch):  # noqa: F811
    from tarp_core.executors.ray_cluster import _env_vars
    from tarp_core.recipes.runner import worker_store_url

    url, password = in_query(postgres_url)
    monkeypatch.delenv("PGPASSWORD", raising=False)
    monkeypatch.setenv("TARP_DB", url)
    given = worker_store_url(url)
    assert password not in given and password not in display_url(url) and password not in without_password(url)
    assert os.environ["PGPASSWORD"] == password
    assert Store(given).list_runs() == []  # libpq takes the password from the environment
    assert "TARP_DB" not in _env_vars() and password not in str(_env_vars())
