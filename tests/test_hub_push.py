"""Dataset cards and --push, offline: LeRobot's push_to_hub against a local fake Hub endpoint; no token leaks."""

import base64
import json
import os
import re
import subprocess
import sys
import textwrap
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import pytest

from lerobot_lhi.errors import UserError
from lerobot_lhi.recording.hub import build_card, dataset_stats, render_card_description
from lerobot_lhi.recording.record import DatasetOptions, EnvOptions, RecordConfig, record

REPO = Path(__file__).resolve().parents[1]
FAKE_TOKEN = "hf_FAKEtokenFORtestsONLY0123456789"


class FakeHub:
    """Just enough of the Hub API for create_repo / upload_folder (regular uploads) / tags."""

    def __init__(self):
        self.calls, self.files, self.auth = [], {}, []
        hub = self

        class H(BaseHTTPRequestHandler):
            def log_message(self, *a):
                pass

            def _body(self):
                n = int(self.headers.get("Content-Length") or 0)
                return self.rfile.read(n) if n else b""

            def _json(self, obj, code=200):
                data = json.dumps(obj).encode()
                self.send_response(code)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                self.wfile.write(data)

            def do_POST(self):
                body = self._body()
                hub.auth.append(self.headers.get("authorization", ""))
                p = self.path.split("?")[0]
                hub.calls.append(("POST", p, body[:2000]))
                if p == "/api/repos/create":
                    req = json.loads(body)
                    rid = f"{req['organization']}/{req['name']}" if req.get("organization") else req["name"]
                    return self._json({"url": f"{hub.url}/datasets/{rid}", "name": req["name"]})
                if "/preupload/" in p:
                    files = json.loads(body)["files"]
                    return self._json(
                        {
                            "files": [
                                {"path": f["path"], "uploadMode": "regular", "shouldIgnore": False}
                                for f in files
                            ]
                        }
                    )
                if "/commit/" in p:
                    for line in body.decode().splitlines():
                        item = json.loads(line)
                        if item.get("key") == "file":
                            hub.files[item["value"]["path"]] = base64.b64decode(item["value"]["content"])
                    return self._json(
                        {
                            "commitUrl": f"{hub.url}/datasets/user/wire_manual/commit/{'a' * 40}",
                            "commitOid": "a" * 40,
                            "success": True,
                        }
                    )
                if "/tag/" in p:
                    return self._json({})
                if p.endswith("/validate-yaml"):
                    return self._json({"errors": [], "warnings": []})
                return self._json({"error": "not faked"}, 404)

            def do_DELETE(self):
                hub.calls.append(("DELETE", self.path, b""))
                return self._json({})

            def do_GET(self):
                hub.calls.append(("GET", self.path, b""))
                return self._json({"error": "not faked"}, 404)

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), H)
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}"
        threading.Thread(target=self.server.serve_forever, daemon=True).start()

    def close(self):
        self.server.shutdown()


@pytest.fixture(scope="module")
def manual_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("hub") / "manual"
    record(
        RecordConfig(
            mode="manual",
            episodes=2,
            progress=False,
            env=EnvOptions(image_size=32),
            dataset=DatasetOptions(repo_id="local/hub_manual", root=str(root), storage="image"),
        )
    )
    return root


def test_card_content(manual_root):
    st = dataset_stats(manual_root)
    assert st["mode"] == "manual" and st["episodes"] == 2 and st["interventions"] == 0
    desc = render_card_description(manual_root, "user/wire_manual")
    assert "Algorithm 1" in desc and "triangular" in desc
    assert not re.search(r"\$[a-z_]+", desc), re.findall(r"\$[a-z_]+", desc)  # every placeholder filled
    for key in (
        "observation.images.left",
        "observation.noise_angles",
        "observation.recovery_steps",
        "intervention",
    ):
        assert f"`{key}`" in desc
    assert "amplitude_max_deg" in desc and "record(" in desc
    card = build_card(manual_root, "user/wire_manual", tags=["mytag"], license="mit").content
    assert card.startswith("---") and "license: mit" in card
    for tag in ("LeRobot", "lerobot-lhi", "manual-demonstrations", "mytag"):
        assert f"- {tag}" in card
    assert "Parallax-based Imitation Learning with Human Intervention" in card
    assert '"observation.executed_action"' in card  # LeRobot embeds meta/info.json


PUSH = textwrap.dedent("""
    import sys
    import huggingface_hub.repocard as rc
    rc.RepoCard.validate = lambda self, repo_type=None: None   # hard-coded huggingface.co URL (docs/DESIGN.md)
    from lerobot_lhi.recording.hub import main
    main(["--repo_id=user/wire_manual", f"--root={sys.argv[1]}", "--private=true", "--tags=[mytag]"])
""")


def test_push_to_fake_hub_without_token_leak(manual_root, tmp_path):
    hub = FakeHub()
    try:
        env = {k: v for k, v in os.environ.items() if not k.startswith("HF_")}
        env.update(
            HF_ENDPOINT=hub.url,
            HF_TOKEN=FAKE_TOKEN,
            HF_HOME=str(tmp_path / "hf_home"),
            HF_HUB_OFFLINE="0",
            HF_HUB_DISABLE_TELEMETRY="1",
            HF_HUB_DISABLE_XET="1",
            MUJOCO_GL="egl",
            OMP_NUM_THREADS="1",
        )
        r = subprocess.run(
            [sys.executable, "-c", PUSH, str(manual_root)],
            cwd=REPO,
            env=env,
            capture_output=True,
            timeout=120,
            text=True,
        )
        assert r.returncode == 0, (r.stdout[-3000:], r.stderr[-3000:])
        create = json.loads(next(b for m, p, b in hub.calls if p == "/api/repos/create"))
        assert (
            (create.get("visibility") == "private" or create.get("private") is True)
            and create["type"] == "dataset"
            and create["name"] == "wire_manual"
        )
        assert "meta/info.json" in hub.files and any(f.startswith("data/") for f in hub.files)
        assert not any(f.startswith("images/") for f in hub.files)
        readme = hub.files["README.md"].decode()
        assert "Algorithm 1" in readme and "- mytag" in readme and "- lerobot-lhi" in readme
        assert any("/tag/v3.0" in p for m, p, b in hub.calls)
        assert all(a == f"Bearer {FAKE_TOKEN}" for a in hub.auth)  # the token went only to the endpoint
        # ... and was never printed or written
        assert FAKE_TOKEN not in r.stdout + r.stderr
        for base in (manual_root, tmp_path / "hf_home"):
            for f in Path(base).rglob("*"):
                if f.is_file():
                    assert FAKE_TOKEN.encode() not in f.read_bytes(), f
    finally:
        hub.close()


def test_push_cli_dry_run_prints_card(manual_root, capsys):
    from lerobot_lhi.recording.hub import main

    main(["--repo_id=user/wire_manual", f"--root={manual_root}", "--dry_run=true"])
    out = capsys.readouterr().out
    assert "Algorithm 1" in out and "- LeRobot" in out
    with pytest.raises(UserError, match="not a LeRobot dataset"):
        main(["--repo_id=user/x", f"--root={manual_root / 'nope'}"])
