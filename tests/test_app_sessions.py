import time

from pano3d.app.sessions import SessionStore


def test_a_session_has_its_own_folder_removed_on_close(tmp_path):
    store = SessionStore(root=tmp_path / "root")
    a, b = store.get("a"), store.get("b")
    assert a.folder != b.folder and a.folder.is_dir() and b.folder.is_dir()
    assert store.get("a") is a and store.by_token(a.token) is a
    assert len(a.token) >= 16 and a.token not in ("a", "b")
    (a.folder / "inputs").mkdir()
    (a.folder / "inputs" / "x.jpg").write_bytes(b"1")
    store.close("a")
    assert not a.folder.exists() and b.folder.is_dir()
    assert store.by_token(a.token) is None and store.by_token("not-a-token") is None
    store.close("a")  # twice is fine
    store.close_all()
    assert not (tmp_path / "root").exists()


def test_the_least_recently_used_idle_session_goes_first(tmp_path):
    store = SessionStore(max_sessions=2, root=tmp_path)
    a, b = store.get("a"), store.get("b")
    time.sleep(0.01)
    store.get("a")  # a is now the more recent
    c = store.get("c")
    assert not b.folder.exists() and a.folder.is_dir() and c.folder.is_dir()
    with c.busy:  # a running session is never evicted, even when it is the oldest
        time.sleep(0.01)
        store.get("a")
        d = store.get("d")
        assert not a.folder.exists() and c.folder.is_dir() and d.folder.is_dir()
    assert len(store) == 2


def test_idle_sessions_expire(tmp_path):
    store = SessionStore(ttl_s=0.05, root=tmp_path)
    old = store.get("old")
    time.sleep(0.1)
    store.get("new")
    assert not old.folder.exists() and len(store) == 1
