"""Shared by every test folder: this folder is on sys.path, so tests import live_server.

FastAPI's TestClient sends "Host: testserver"; the server answers only for the Host names it
allows (server/origin.py), so the tests allow that one name through the environment, as an
operator would configure a name of the lab (QUARTERCAR_ALLOWED_HOSTS). Tests of the Host
rule pass their own allowed_hosts.
"""

import os

os.environ.setdefault("QUARTERCAR_ALLOWED_HOSTS", "testserver")
