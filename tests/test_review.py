"""The review page: HTTP hardening (127.0.0.1, traversal, oversized/malformed requests) and a real headless
browser (Debian's chromium through selenium) pressing the keys."""

import http.client
import json
import shutil
import threading

import pytest

from gsrealblur.curate.filter import read_reviews
from gsrealblur.curate.review import make_server

from test_curate import make_scene


@pytest.fixture
def server(tmp_path):
    refined, renders, scores = make_scene(tmp_path)
    srv = make_server("s1", renders, scores, None, tmp_path / "reviews" / "s1.tsv", port=0)
    thread = threading.Thread(target=srv.serve_forever, daemon=True)
    thread.start()
    yield srv, tmp_path
    srv.shutdown()
    srv.server_close()


def request(srv, method, path, body=None, headers=None):
    conn = http.client.HTTPConnection("127.0.0.1", srv.server_address[1], timeout=10)
    conn.request(method, path, body=body, headers=headers or {})
    resp = conn.getresponse()
    data = resp.read()
    conn.close()
    return resp.status, data


def test_server_listens_on_loopback_only_and_serves_only_the_scene_images(server):
    srv, tmp_path = server
    assert srv.server_address[0] == "127.0.0.1"
    status, page = request(srv, "GET", "/")
    assert status == 200 and b"Scene s1" in page
    status, items = request(srv, "GET", "/api/items")
    items = json.loads(items)["items"]
    assert [i["name"] for i in items] == [f"{i:06d}.png" for i in range(1, 6)]
    assert not any(k.endswith("_path") for k in items[0])  # server-side paths are not exposed
    status, png = request(srv, "GET", "/img/sharp/000004.png")
    assert status == 200 and png[:4] == b"\x89PNG"
    (tmp_path / "secret.txt").write_text("private")
    for bad in ("/img/sharp/..%2F..%2Fsecret.txt", "/img/sharp/../../secret.txt", "/../secret.txt", "/img/sharp/%2e%2e%2fsecret.txt"):
        status, body = request(srv, "GET", bad)
        assert status in (400, 404) and b"private" not in body
    assert request(srv, "GET", "/img/sharp/000000.png")[0] == 404  # a frame without a render
    assert request(srv, "GET", "/img/passwd/000004.png")[0] == 404


def test_server_rejects_oversized_malformed_and_invalid_decisions(server):
    srv, tmp_path = server
    path = tmp_path / "reviews" / "s1.tsv"
    status, _ = request(srv, "POST", "/api/decision", body=b"x" * 10000, headers={"Content-Type": "application/json"})
    assert status == 413
    assert request(srv, "POST", "/api/decision", body=b"{not json", headers={"Content-Type": "application/json"})[0] == 400
    assert request(srv, "POST", "/api/decision", body=b"[1, 2]")[0] == 400
    assert request(srv, "POST", "/api/decision", body=json.dumps({"name": "000004.png", "decision": "maybe"}).encode())[0] == 400
    assert request(srv, "POST", "/api/decision", body=json.dumps({"name": "../x.png", "decision": "accept"}).encode())[0] == 400
    assert not path.exists()  # nothing invalid was written
    status, body = request(srv, "POST", "/api/decision", body=json.dumps({"name": "000004.png", "decision": "reject"}).encode())
    assert status == 200 and json.loads(body)["decisions"] == {"000004.png": "reject"}

    def hammer(k):
        for i in range(15):
            request(srv, "POST", "/api/decision", body=json.dumps({"name": f"{1 + (i + k) % 5:06d}.png", "decision": ["accept", "reject"][i % 2]}).encode())

    threads = [threading.Thread(target=hammer, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    table = read_reviews(path)  # still a valid decisions file after concurrent writes
    assert sorted(table.name) == [f"{i:06d}.png" for i in range(1, 6)]


def chromium_driver():
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    driver = shutil.which("chromedriver")
    if not (chromium and driver):
        pytest.skip("chromium and chromedriver not installed (.ci/run installs them with apt-get)")
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = chromium
    for arg in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--disable-gpu"):
        opts.add_argument(arg)
    return webdriver.Chrome(service=Service(driver), options=opts)


@pytest.mark.slow
def test_keyboard_review_in_a_headless_browser_writes_the_decisions_file(server):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    srv, tmp_path = server
    path = tmp_path / "reviews" / "s1.tsv"
    browser = chromium_driver()
    try:
        browser.get(f"http://127.0.0.1:{srv.server_address[1]}/")
        status = browser.find_element(By.ID, "status")
        wait = WebDriverWait(browser, 10)
        wait.until(lambda b: status.get_attribute("data-name") == "000001.png")
        loaded = "const i = document.getElementById('blurry'); return i.complete ? i.naturalWidth : -1"
        wait.until(lambda b: b.execute_script(loaded) != -1)
        assert browser.execute_script(loaded) == 320  # the blurry frame was served and decoded (0: a broken image)
        body = browser.find_element(By.TAG_NAME, "body")

        def press(key, expect_name):
            body.send_keys(key)
            wait.until(lambda b: status.get_attribute("data-name") == expect_name)

        press("a", "000002.png")  # accept 1, advance
        press("r", "000003.png")  # reject 2, advance
        press("n", "000004.png")  # skip 3
        press("r", "000005.png")  # reject 4
        wait.until(lambda b: len(read_reviews(path)) == 3)
        press("u", "000004.png")  # undo the rejection of 4: back to it
        wait.until(lambda b: len(read_reviews(path)) == 2)
        press("a", "000005.png")
        wait.until(lambda b: len(read_reviews(path)) == 3)
        wait.until(lambda b: browser.execute_script("return document.getElementById('sharp').naturalWidth") == 320)
    finally:
        browser.quit()
    decisions = read_reviews(path).set_index("name").decision.to_dict()
    assert decisions == {"000001.png": "accept", "000002.png": "reject", "000004.png": "accept"}
