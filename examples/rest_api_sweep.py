"""Submit a sweep to a running service (``kafo-tuner serve``), follow its progress, fetch its result and figures.

Run: python examples/rest_api_sweep.py [http://127.0.0.1:8000] [TOKEN]   (standard library only)
"""

import json
import sys
import time
import urllib.request

URL = sys.argv[1] if len(sys.argv) > 1 else "http://127.0.0.1:8000"
HEADERS = {"Content-Type": "application/json"}
if len(sys.argv) > 2:
    HEADERS["Authorization"] = f"Bearer {sys.argv[2]}"


def call(path: str, body: dict | None = None) -> dict:
    """One request to the service; the decoded JSON answer."""
    data = None if body is None else json.dumps(body).encode()
    request = urllib.request.Request(URL + path, data=data, headers=HEADERS, method="POST" if data else "GET")
    with urllib.request.urlopen(request, timeout=30) as response:
        return json.load(response)


job = call("/v1/sweeps", {"subject": {"mass_kg": 72, "height_m": 1.72, "sex": "male"},
                          "grid": {"k_a": [30]}, "settings": {"mesh": "coarse"}})
print("submitted", job["id"])
while (status := call(f"/v1/sweeps/{job['id']}"))["status"] in ("queued", "running"):
    p = status["progress"]
    print(f"  {status['status']}: {p['done']}/{p['total']} {p['current'] or ''}")
    time.sleep(2)
print("finished:", status["status"], status.get("error") or "")
if status["result"]:
    rec = status["result"]["recommendation"]
    print("recommendation:", rec["label"], "-", rec["reason"])
    print("figures:", ", ".join(call(f"/v1/sweeps/{job['id']}/figures")["figures"]))
