"""The client against a real `mocapdb serve` (one server for the whole module; see
mocapdb_server.py). Run: MOCAPDB_BIN=target/release/mocapdb PYTHONPATH=clients/python \
python3 -m unittest discover -s clients/python/tests -v
"""

import hashlib
import math
import os
import shutil
import socket
import tempfile
import unittest
import uuid

import mocapdb_client
from mocapdb_client import (
    Busy,
    Client,
    Conflict,
    ConnectionFailed,
    FilesRefused,
    FolderUpload,
    InvalidInput,
    MocapdbError,
    NotFound,
    PayloadTooLarge,
    ServerError,
    Unauthorized,
    UnsupportedMediaType,
    select_markers,
)
from mocapdb_client.errors import error_for
from mocapdb_server import SAMPLE, Server, note

TOKEN = "py-client-test-token"
SAMPLE_NAMES = {"01_01", "02_01", "02_05", "07_01", "07_12", "85_02"}
WALK = os.path.join(SAMPLE, "c3d", "07_12.c3d")  # 263 frames
# A small body limit and memory budget, so 413 is reachable with a small request.
BODY_LIMIT = 4 << 20
MEMORY_BUDGET = 16 << 20
# Where a test expects the query's own take first, refinement gets time enough to reach it on
# a loaded machine (candidates past the budget rank after the refined ones).
BUDGET = 5000

server = None
db = None  # with the token
tmp = None


def setUpModule():
    global server, db, tmp
    server = Server(token=TOKEN, env={
        "MOCAPDB__SERVER__BODY_LIMIT_BYTES": str(BODY_LIMIT),
        "MOCAPDB__SERVER__MAX_REQUEST_MEMORY_BYTES": str(MEMORY_BUDGET),
    })
    note(f"mocapdb serve at {server.url}, ready in {server.startup_secs:.1f} s")
    db = Client(server.url, token=TOKEN, timeout=60)
    tmp = tempfile.mkdtemp(prefix="mocapdb-pyclient-files-")


def tearDownModule():
    if server is not None:
        server.stop()
    if tmp is not None:
        shutil.rmtree(tmp, ignore_errors=True)


def take_id(name):
    t = db.find_take(name)
    assert t is not None, f"no take named {name}"
    return t["id"]


class ServiceAndModel(unittest.TestCase):
    def test_health_and_ready(self):
        self.assertEqual(db.health(), {"status": "alive"})
        r = db.ready()
        self.assertEqual(r["status"], "ready")
        self.assertEqual(r["model_leaves"], len(db.leaves()))

    def test_model(self):
        m = db.model()
        self.assertEqual(len(m["markers"]), 41)
        self.assertTrue(set(m["principal_markers"]) <= set(m["markers"]))
        self.assertTrue(set(m["root_markers"]) <= set(m["markers"]))
        self.assertEqual(m["trained_on"]["takes"], 6)
        self.assertGreater(m["leaves"], 1)

    def test_leaves_and_leaf(self):
        m = db.model()
        leaves = db.leaves()
        self.assertEqual(len(leaves), m["leaves"])
        leaf = db.leaf(leaves[-1]["id"])
        self.assertEqual(leaf["id"], leaves[-1]["id"])
        self.assertEqual(len(leaf["mean"]), 3 * len(m["markers"]))
        self.assertEqual(len(leaf["axes"]), len(leaf["stddev_mm"]))
        with self.assertRaises(NotFound):
            db.leaf(10**6)


class Takes(unittest.TestCase):
    def test_pages_and_iterator(self):
        page = db.takes(offset=0, limit=2)
        self.assertEqual(len(page["takes"]), 2)
        self.assertEqual((page["offset"], page["limit"]), (0, 2))
        total = page["total"]
        self.assertGreaterEqual(total, 6)
        second = db.takes(offset=2, limit=2)["takes"]
        self.assertFalse({t["id"] for t in page["takes"]} & {t["id"] for t in second})
        # page_size 2 needs several pages; the iterator must cross them without loss or repeat.
        every = list(db.iter_takes(page_size=2))
        ids = [t["id"] for t in every]
        self.assertEqual(len(ids), len(set(ids)))
        self.assertEqual(len(ids), db.takes(limit=1)["total"])
        self.assertTrue(SAMPLE_NAMES <= {t["name"] for t in every})
        with self.assertRaises(InvalidInput) as cm:
            db.takes(limit=0)
        self.assertEqual(cm.exception.status, 400)

    def test_take_and_frames(self):
        tid = take_id("07_12")
        t = db.take(tid)
        self.assertEqual((t["id"], t["name"], t["frames"]), (tid, "07_12", 263))
        self.assertEqual(t["import"]["format"], "c3d")
        part = db.frames(tid, start=10, stop=20)
        self.assertEqual((part["from"], part["to"]), (10, 20))
        self.assertEqual(len(part["frames"]), 10)
        self.assertTrue(all(len(r) == 3 * len(part["labels"]) for r in part["frames"]))
        whole = db.frames(tid)
        self.assertEqual(len(whole["frames"]), 263)
        self.assertEqual(whole["frames"][10:20], part["frames"])
        with self.assertRaises(InvalidInput) as cm:
            db.frames(tid, start=0, stop=10_000)
        self.assertEqual(cm.exception.status, 422)
        with self.assertRaises(NotFound) as cm:
            db.take(987654)
        self.assertEqual((cm.exception.status, cm.exception.code), (404, "not_found"))
        with self.assertRaises(NotFound):
            db.frames(987654)

    def test_upload_path_conflict_replace_delete(self):
        path = os.path.join(tmp, "pyclient_walk.c3d")
        shutil.copyfile(WALK, path)
        done = db.upload(path)
        self.assertEqual(done["name"], "pyclient_walk")  # the file's stem
        self.assertEqual(done["frames"], 263)
        self.assertEqual(done["import"]["format"], "c3d")
        self.assertEqual(db.find_take("pyclient_walk")["id"], done["id"])
        # The same bytes again: a retry, answered with the stored take.
        self.assertEqual(db.upload(path)["id"], done["id"])
        with self.assertRaises(Conflict) as cm:
            db.upload(os.path.join(SAMPLE, "c3d", "02_05.c3d"), name="pyclient_walk")
        self.assertEqual(cm.exception.status, 409)
        self.assertIn("pyclient_walk", cm.exception.message)
        again = db.upload(path, replace=True)
        self.assertEqual(again["name"], "pyclient_walk")
        self.assertEqual(db.take(again["id"])["frames"], 263)
        db.delete(again["id"])
        with self.assertRaises(NotFound):
            db.take(again["id"])
        with self.assertRaises(NotFound):
            db.delete(again["id"])
        self.assertIsNone(db.find_take("pyclient_walk"))

    def test_upload_bytes_with_format(self):
        with open(WALK, "rb") as f:
            data = f.read()
        done = db.upload(data, name="pyclient_bytes", format="c3d")
        self.assertEqual((done["name"], done["frames"]), ("pyclient_bytes", 263))
        db.delete(done["id"])

    def test_upload_folder(self):
        folder = os.path.join(tmp, "folder")
        os.makedirs(folder, exist_ok=True)
        for n in ("pyf_a", "pyf_b"):
            shutil.copyfile(WALK, os.path.join(folder, n + ".c3d"))
        with open(os.path.join(folder, "notes.txt"), "w") as f:
            f.write("not a take")
        done = db.upload_folder(folder)
        self.assertEqual([d["name"] for d in done], ["pyf_a", "pyf_b"])
        for d in done:
            db.delete(d["id"])

    def test_upload_folder_goes_past_refused_files_and_reports_them(self):
        folder = os.path.join(tmp, "refusals")
        os.makedirs(folder, exist_ok=True)
        shutil.copyfile(WALK, os.path.join(folder, "pyr_a.c3d"))
        with open(os.path.join(folder, "pyr_b.c3d"), "wb") as f:
            f.write(b"not a c3d file at all")
        # pyr_c is stored with other bytes: the folder's pyr_c is a conflict.
        other = db.upload(os.path.join(SAMPLE, "c3d", "02_01.c3d"), name="pyr_c")
        shutil.copyfile(WALK, os.path.join(folder, "pyr_c.c3d"))
        shutil.copyfile(WALK, os.path.join(folder, "pyr_d.c3d"))
        try:
            with self.assertRaises(FilesRefused) as cm:
                db.upload_folder(folder)
            e = cm.exception
            self.assertIsInstance(e, MocapdbError)
            self.assertEqual(e.code, "files_refused")
            # Every file was tried: those after the refused ones are stored too.
            self.assertEqual([d["name"] for d in e.stored], ["pyr_a", "pyr_d"])
            self.assertEqual([os.path.basename(r.path) for r in e.refused],
                             ["pyr_b.c3d", "pyr_c.c3d"])
            self.assertIsInstance(e.refused[0].error, InvalidInput)
            self.assertEqual(e.refused[0].error.code, "malformed_file")
            self.assertIsInstance(e.refused[1].error, Conflict)
            self.assertIn("pyr_b.c3d", str(e))
            self.assertIn("pyr_c.c3d: 409 exists", str(e))
            self.assertIsNotNone(db.find_take("pyr_d"))
            # The same folder again, reporting instead of raising: the stored takes answer
            # as they are (same bytes), the refusals are the same.
            done = db.upload_folder(folder, raise_on_refused=False)
            self.assertIsInstance(done, FolderUpload)
            self.assertEqual([d["id"] for d in done], [d["id"] for d in e.stored])
            self.assertEqual(len(done.refused), 2)
            self.assertEqual(done.stored, list(done))
        finally:
            for n in ("pyr_a", "pyr_c", "pyr_d"):
                t = db.find_take(n)
                if t is not None:
                    db.delete(t["id"])
        self.assertEqual(other["name"], "pyr_c")

    def test_upload_folder_stops_at_an_answer_every_file_would_get(self):
        folder = os.path.join(tmp, "unauthorized")
        os.makedirs(folder, exist_ok=True)
        for n in ("pyu_a", "pyu_b"):
            shutil.copyfile(WALK, os.path.join(folder, n + ".c3d"))
        with self.assertRaises(Unauthorized):
            Client(server.url).upload_folder(folder)
        self.assertIsNone(db.find_take("pyu_a"))

    def test_an_implausible_unit_is_refused_unless_forced(self):
        bvh = os.path.join(SAMPLE, "bvh", "07_02.bvh")  # CMU units: a 1.67 m performer
        with self.assertRaises(InvalidInput) as cm:
            db.upload(bvh, name="pyunit", unit="inch")
        self.assertEqual(cm.exception.code, "implausible_unit")
        self.assertIn("0.75 m tall", cm.exception.message)
        self.assertIsNone(db.find_take("pyunit"))
        try:
            done = db.upload(bvh, name="pyunit", unit="inch", unit_force=True)
            db.delete(done["id"])
        except InvalidInput as e:
            # A marker model refuses a skeleton, but not for its unit any more.
            self.assertNotEqual(e.code, "implausible_unit")

    def test_download_c3d_round_trip(self):
        tid = take_id("07_12")
        path = os.path.join(tmp, "part.c3d")
        data = db.download_c3d(tid, path, start=0, stop=30)
        with open(path, "rb") as f:
            self.assertEqual(f.read(), data)
        self.assertEqual(data[1], 0x50)  # the C3D header's key byte
        back = db.upload(path, name="pyclient_roundtrip")
        self.assertEqual(back["frames"], 30)
        original = db.frames(tid, 0, 30)["frames"]
        decoded = db.frames(back["id"])["frames"]
        pairs = [(a, b) for ra, rb in zip(original, decoded) for a, b in zip(ra, rb)]
        self.assertEqual([a is None for a, _ in pairs], [b is None for _, b in pairs])
        worst = max(abs(a - b) for a, b in pairs if a is not None)
        # Stored within the model's tolerance twice over.
        self.assertLess(worst, 4 * db.model()["tolerance_mm"])
        db.delete(back["id"])
        self.assertGreater(len(db.download_c3d(tid)), len(data))

    def test_export_trc_and_csv(self):
        tid = take_id("07_12")
        path = os.path.join(tmp, "part.trc")
        trc = db.export(tid, "trc", path, start_s=0.5, stop_s=1.0, fps=60).decode()
        with open(path) as f:
            self.assertEqual(f.read(), trc)
        lines = trc.split("\n")
        self.assertTrue(lines[0].startswith("PathFileType\t4\t(X/Y/Z)"))
        keys, values = lines[1].split("\t"), lines[2].split("\t")
        meta = dict(zip(keys, values))
        self.assertEqual((meta["DataRate"], meta["NumFrames"], meta["Units"]), ("60", "30", "mm"))
        # 60 Hz frame k is 120 Hz frame 2k: the first row is frame 60 of the take.
        first = [float(v) for v in lines[6].split("\t")[2:5]]
        expected = db.frames(tid, 60, 61)["frames"][0][:3]
        for a, b in zip(first, expected):
            self.assertAlmostEqual(a, b, delta=0.006)
        import csv, io
        rows = list(csv.reader(io.StringIO(db.export(tid, "csv", start=0, stop=10).decode())))
        self.assertEqual(rows[0][:3], ["frame", "time_s", db.model()["markers"][0] + "_x"])
        self.assertEqual(len(rows), 11)
        with self.assertRaises(InvalidInput) as cm:
            db.export(tid, "trc", fps=0.5)
        self.assertEqual((cm.exception.status, cm.exception.code), (422, "invalid_parameter"))
        with self.assertRaises(ValueError):
            db.export(tid, "xlsx")

    def test_upload_frames_json(self):
        tid = take_id("07_12")
        src = db.frames(tid, 0, 60)
        rows = [list(r) for r in src["frames"]]
        rows[5][0] = float("nan")  # a gap: sent as null
        done = db.upload_frames(src["labels"], rows, fps=src["fps"], name="pyclient_json")
        self.assertEqual((done["name"], done["frames"]), ("pyclient_json", 60))
        self.assertEqual(done["import"]["format"], "json")
        # The same frames again are a retry (the stored take); other frames a conflict.
        again = db.upload_frames(src["labels"], rows, fps=src["fps"], name="pyclient_json")
        self.assertEqual(again["id"], done["id"])
        with self.assertRaises(Conflict):
            db.upload_frames(src["labels"], rows[1:], fps=src["fps"], name="pyclient_json")
        db.delete(done["id"])
        with self.assertRaises(InvalidInput) as cm:
            db.upload_frames(["NOT_A_MARKER"], [[1.0, 2.0, 3.0]], name="pyclient_bad")
        self.assertEqual((cm.exception.status, cm.exception.code), (422, "unknown_markers"))

    def test_signature(self):
        tid = take_id("07_12")
        s = db.signature(tid)
        self.assertEqual((s["id"], s["frames"], s["level"]), (tid, 263, "leaf"))
        self.assertEqual(s["runs"][0]["from"], 0)
        self.assertEqual(s["runs"][-1]["to"], 263)
        self.assertEqual(s["transitions"], [r["from"] for r in s["runs"][1:]])


class TagsAndRetries(unittest.TestCase):
    def test_tags_filters_and_cursor_pages(self):
        a = db.upload(WALK, name="pytag_a", tags=["py-tags", "walk"])
        b = db.upload(WALK, name="pytag_b", tags=["py-tags"])
        self.assertEqual(a["tags"], ["py-tags", "walk"])
        got = [t["name"] for t in db.iter_takes(page_size=1, tags=["py-tags"])]
        self.assertEqual(got, ["pytag_a", "pytag_b"])
        page = db.takes(limit=1, tags=["py-tags"])
        self.assertEqual((page["total"], [t["name"] for t in page["takes"]]), (2, ["pytag_a"]))
        nxt = db.takes(limit=1, tags=["py-tags"], cursor=page["next"])
        self.assertEqual(([t["name"] for t in nxt["takes"]], nxt["next"]), (["pytag_b"], None))
        self.assertEqual([t["name"] for t in db.iter_takes(tags=["py-tags", "walk"])],
                         ["pytag_a"])
        self.assertEqual([t["name"] for t in db.iter_takes(name_prefix="pytag_")],
                         ["pytag_a", "pytag_b"])
        self.assertEqual(db.set_tags(b["id"], ["x", "py-tags"])["tags"], ["py-tags", "x"])
        self.assertEqual(db.edit_tags(b["id"], add=["y"], remove=["x"])["tags"], ["py-tags", "y"])
        hits = db.search(take=a["id"], start=0, stop=120, k=3, tags=["y"], budget_ms=BUDGET)
        self.assertEqual({h["take"] for h in hits["hits"]}, {b["id"]})
        hits = db.search(take=a["id"], start=0, stop=120, k=3, name_prefix="pytag_a",
                         budget_ms=BUDGET)
        self.assertEqual({h["take"] for h in hits["hits"]}, {a["id"]})
        with self.assertRaises(InvalidInput) as cm:
            db.set_tags(a["id"], ["no spaces"])
        self.assertEqual((cm.exception.status, cm.exception.code), (422, "invalid_tags"))
        with self.assertRaises(InvalidInput) as cm:
            db.takes(tags=[f"t{i}" for i in range(9)])
        self.assertEqual(cm.exception.code, "invalid_tags")
        for t in (a, b):
            db.delete(t["id"])

    def test_idempotency_key_makes_an_unnamed_retry_safe(self):
        key = "py-" + uuid.uuid4().hex
        with open(WALK, "rb") as f:
            data = f.read()
        first = db.upload(data, format="c3d", idempotency_key=key, tags=["py-idem"])
        again = db.upload(data, format="c3d", idempotency_key=key)
        self.assertEqual(again["id"], first["id"])
        self.assertEqual(again["content_sha256"], hashlib.sha256(data).hexdigest())
        with open(os.path.join(SAMPLE, "c3d", "02_05.c3d"), "rb") as f:
            other = f.read()
        with self.assertRaises(InvalidInput) as cm:
            db.upload(other, format="c3d", idempotency_key=key)
        self.assertEqual((cm.exception.status, cm.exception.code),
                         (422, "idempotency_key_reused"))
        with self.assertRaises(InvalidInput) as cm:
            db.upload(data, format="c3d", idempotency_key="not a key")
        self.assertEqual(cm.exception.code, "invalid_idempotency_key")
        self.assertEqual(len(list(db.iter_takes(tags=["py-idem"]))), 1)
        db.delete(first["id"])


class Search(unittest.TestCase):
    def test_by_take_range(self):
        q = take_id("01_01")
        r = db.search(take=q, start=0, stop=240, k=3, budget_ms=BUDGET)
        self.assertEqual(r["query_frames"], 240)
        self.assertTrue(1 <= len(r["hits"]) <= 3)
        top = r["hits"][0]
        self.assertEqual(top["take"], q)  # the query's own frames are its best match
        self.assertIn("dtw_cost", top)  # refined by default
        self.assertIn("alignment", top)
        self.assertIn("refine", r)

    def test_exclude_self_takes_and_unrefined(self):
        q = take_id("01_01")
        r = db.search(take=q, start=0, stop=240, k=5, exclude_self=True)
        self.assertTrue(r["hits"])
        self.assertNotIn(q, {h["take"] for h in r["hits"]})
        only = [take_id("02_05"), take_id("85_02")]
        r = db.search(take=q, start=0, stop=240, k=5, takes=only)
        self.assertTrue(r["hits"])
        self.assertTrue({h["take"] for h in r["hits"]} <= set(only))
        r = db.search(take=q, start=0, stop=240, k=2, refine=False)
        self.assertTrue(all("dtw_cost" not in h for h in r["hits"]))
        self.assertNotIn("refine", r)
        r = db.search(take=q, start=0, stop=240, k=2, candidates=4, budget_ms=500, align=False)
        self.assertTrue(all("alignment" not in h for h in r["hits"]))

    def test_by_frames(self):
        q = take_id("01_01")
        f = db.frames(q, 0, 240)
        for r in (db.search(frames=f, k=3, budget_ms=BUDGET),
                  db.search(frames=f["frames"], labels=f["labels"], fps=f["fps"], k=3,
                            budget_ms=BUDGET)):
            self.assertEqual(r["query_frames"], 240)
            self.assertEqual(r["hits"][0]["take"], q)
        m = db.model()
        few = m["principal_markers"] + m["root_markers"]
        r = db.search(frames=select_markers(f, few), labels=few, k=3, budget_ms=BUDGET)
        self.assertEqual(r["hits"][0]["take"], q)

    def test_errors(self):
        q = take_id("01_01")
        with self.assertRaises(ValueError):
            db.search()
        with self.assertRaises(InvalidInput) as cm:
            db.search(take=q, k=0)
        self.assertEqual((cm.exception.status, cm.exception.code), (422, "invalid_parameter"))
        with self.assertRaises(InvalidInput) as cm:
            db.search(take=q, refine=False, candidates=3)
        self.assertEqual((cm.exception.status, cm.exception.code), (422, "invalid_parameter"))
        with self.assertRaises(InvalidInput) as cm:
            db.search(take=q, start=100, stop=50)
        self.assertEqual((cm.exception.status, cm.exception.code), (422, "invalid_range"))
        with self.assertRaises(NotFound):
            db.search(take=987654)


class Estimate(unittest.TestCase):
    def test_from_principal_markers(self):
        m = db.model()
        few = m["principal_markers"] + m["root_markers"]
        f = db.frames(take_id("02_05"), 100, 160)
        self.assertEqual(select_markers(f, [f["labels"][1], f["labels"][0]])[7],
                         f["frames"][7][3:6] + f["frames"][7][0:3])
        with self.assertRaises(ValueError):
            select_markers(f, ["NOT_A_MARKER"])
        r = db.estimate(few, select_markers(f, few), fps=f["fps"])
        self.assertEqual(r["labels"], m["markers"])
        self.assertEqual(len(r["frames"]), 60)
        self.assertEqual(r["undecided_frames"], [])
        sq, n = 0.0, 0
        for est, actual in zip(r["frames"], f["frames"]):
            self.assertEqual(est["method"], "principal_map")
            pose = est["pose"]
            self.assertEqual(len(pose), 3 * len(m["markers"]))
            # Given markers come back as measured.
            for lab in few:
                i, j = r["labels"].index(lab), f["labels"].index(lab)
                self.assertAlmostEqual(pose[3 * i], actual[3 * j], places=2)
            for lab in m["markers"]:
                i, j = r["labels"].index(lab), f["labels"].index(lab)
                sq += sum((pose[3 * i + c] - actual[3 * j + c]) ** 2 for c in range(3))
                n += 1
        rms = math.sqrt(sq / n)
        note(f"estimate from {len(few)} markers: RMS {rms:.1f} mm per marker")
        self.assertLess(rms, 80.0)  # a pose, not noise (the body is ~1700 mm)

    def test_gaps_and_errors(self):
        f = db.frames(take_id("07_12"), 0, 60)
        rows = [list(x) for x in f["frames"]]
        lab = db.model()["principal_markers"][0]
        j = f["labels"].index(lab)
        rows[20][3 * j: 3 * j + 3] = [None, float("nan"), None]
        r = db.estimate(f["labels"], rows)
        self.assertEqual(r["frames"][20]["method"], "filled")
        self.assertEqual(r["frames"][30]["method"], "measured")
        self.assertTrue(all(v is not None for v in r["frames"][20]["pose"]))
        self.assertGreater(r["frames"][20]["expected_error_mm"][j], 0.0)
        self.assertEqual(len(r["frames"][20]["mix"][j]), 3)
        self.assertIsNone(r["frames"][20]["mix"][0 if j else 1])
        self.assertEqual(r["frames"][30]["expected_error_mm"][j], 0.0)
        self.assertTrue(any(g["marker"] == lab and g["start"] == 20 for g in r["gaps"]))
        # A marker jumping metres in a frame is refused by name, unless allowed.
        jumped = [list(x) for x in rows]
        jumped[40][3 * j] += 5000.0
        with self.assertRaises(InvalidInput) as cm:
            db.estimate(f["labels"], jumped)
        self.assertEqual((cm.exception.status, cm.exception.code), (422, "impossible_samples"))
        self.assertIn(lab, str(cm.exception))
        self.assertEqual(db.estimate(f["labels"], jumped, allow_jumps=True)["frames"][20]["method"],
                         "filled")
        # A stored take's own gaps (07_12 lacks LHEE in its first frames), filled on request.
        stored = db.frames(take_id("07_12"), 0, 10, fill=True)
        heel = stored["labels"].index("LHEE")
        self.assertIsNotNone(stored["frames"][0][3 * heel])
        self.assertIsNone(db.frames(take_id("07_12"), 0, 10)["frames"][0][3 * heel])
        self.assertTrue(any(g["marker"] == "LHEE" for g in stored["gaps"]))
        self.assertEqual(len(stored["expected_error_mm"]), 10)
        with self.assertRaises(InvalidInput) as cm:
            db.estimate(["NOT_A_MARKER"], [[0.0, 0.0, 0.0]])
        self.assertEqual((cm.exception.status, cm.exception.code), (422, "unknown_markers"))
        with self.assertRaises(InvalidInput) as cm:
            db.estimate(f["labels"], f["frames"], fps=0.5)
        self.assertEqual((cm.exception.status, cm.exception.code), (422, "invalid_fps"))

    def test_estimate_bone_lengths_take_or_off(self):
        f = db.frames(take_id("07_12"), 0, 60)
        few = db.model()["principal_markers"] + db.model()["root_markers"]
        rows = select_markers(f, few)
        held = db.estimate(few, rows, fps=f["fps"])
        free = db.estimate(few, rows, fps=f["fps"], bone_lengths="off")
        same_binary = db.estimate_f32(few, rows, fps=f["fps"], bone_lengths="off")
        diff = max(abs(a - b) for h, o in zip(held["frames"], free["frames"])
                   for a, b in zip(h["pose"], o["pose"]))
        self.assertGreater(diff, 1.0)  # the model holds some bones: estimates move
        width = 3 * len(same_binary["labels"])
        self.assertAlmostEqual(same_binary["poses"][width + 5], free["frames"][1]["pose"][5], delta=0.006)
        with self.assertRaises(InvalidInput) as cm:
            db.estimate(few, rows, bone_lengths="sometimes")
        self.assertEqual((cm.exception.status, cm.exception.code), (422, "invalid_parameter"))

    def test_binary_estimate_matches_json(self):
        f = db.frames(take_id("07_12"), 0, 40)
        few = db.model()["principal_markers"] + db.model()["root_markers"]
        rows = select_markers(f, few)
        rows[3][0:3] = [None, None, None]  # a missing principal marker: gap filling
        j = db.estimate(few, rows, fps=f["fps"])
        b = db.estimate_f32(few, rows, fps=f["fps"])
        self.assertEqual((b["labels"], b["fps"]), (j["labels"], f["fps"]))
        self.assertEqual(b["methods"], [x["method"] for x in j["frames"]])
        self.assertEqual(b["leaves"], [x["leaf"] for x in j["frames"]])
        self.assertEqual(b["methods"][3], "filled")
        width = 3 * len(b["labels"])
        self.assertEqual(len(b["poses"]), 40 * width)
        for k, est in enumerate(j["frames"]):
            for i, v in enumerate(est["pose"]):
                self.assertAlmostEqual(b["poses"][k * width + i], v, delta=0.006)
        # The error block says what the JSON fields say.
        markers = len(b["labels"])
        self.assertEqual(len(b["expected_error_mm"]), 40 * markers)
        for k, est in enumerate(j["frames"]):
            for p, e in enumerate(est["expected_error_mm"]):
                got = b["expected_error_mm"][k * markers + p]
                if e is None:
                    self.assertTrue(math.isnan(got))
                else:
                    self.assertAlmostEqual(got, e, delta=0.006)
                flags = b["sample_flags"][k * markers + p]
                self.assertEqual(est["mix"][p] is None, flags & 2 == 0)
                self.assertEqual(p in est["low_confidence"], flags & 1 == 1)
        with self.assertRaises(InvalidInput) as cm:
            db.estimate_f32(["NOT_A_MARKER"], [[0.0, 0.0, 0.0]])
        self.assertEqual((cm.exception.status, cm.exception.code), (422, "unknown_markers"))

    def test_over_memory_budget_is_payload_too_large(self):
        few = db.model()["principal_markers"] + db.model()["root_markers"]
        rows = [[0] * (3 * len(few))] * 20_000  # ~1.4 MB of JSON, far over 16 MiB of work
        with self.assertRaises(PayloadTooLarge) as cm:
            db.estimate(few, rows)
        self.assertEqual((cm.exception.status, cm.exception.code), (413, "over_memory_budget"))

    def test_compress(self):
        r = db.compress(WALK, tolerance_mm=5)
        self.assertEqual(r["frames"], 263)
        self.assertGreater(r["ratio"], 1.0)
        self.assertLessEqual(r["max_error_mm"], 5.0 + 1e-6)
        self.assertEqual(len(r["frame_error_mm"]), 263)
        with self.assertRaises(InvalidInput):
            db.compress(WALK, tolerance_mm=0.001)


class Errors(unittest.TestCase):
    def test_writes_need_the_token(self):
        anon = Client(server.url)
        self.assertGreaterEqual(anon.takes()["total"], 6)  # reads need none
        with self.assertRaises(Unauthorized) as cm:
            anon.upload(WALK, name="pyclient_anon")
        self.assertEqual((cm.exception.status, cm.exception.code), (401, "unauthorized"))
        wrong = Client(server.url, token="not-the-token")
        with self.assertRaises(Unauthorized):
            wrong.delete(take_id("07_12"))
        self.assertEqual(db.take(take_id("07_12"))["frames"], 263)  # not deleted
        self.assertIsNone(db.find_take("pyclient_anon"))

    def test_unsupported_and_malformed_bodies(self):
        with self.assertRaises(UnsupportedMediaType) as cm:
            db.upload(b"these bytes are no motion file", name="pyclient_junk")
        self.assertEqual(cm.exception.status, 415)
        with self.assertRaises(InvalidInput) as cm:
            db.upload(b"these bytes are no motion file", name="pyclient_junk", format="c3d")
        self.assertEqual(cm.exception.status, 422)
        # A BVH skeleton and an ASF/AMC pair go to the service's skeleton body (multipart
        # included), not the marker one; a body that is not there is named.
        bvh = db.upload(os.path.join(SAMPLE, "bvh", "07_01.bvh"), name="pyclient_bvh")
        self.assertEqual(bvh["body"], "canonical-humanoid")
        amc = db.upload_asf_amc(os.path.join(SAMPLE, "asfamc", "02.asf"),
                                os.path.join(SAMPLE, "asfamc", "02_01.amc"), name="pyclient_amc")
        self.assertEqual(amc["body"], "canonical-humanoid")
        for t in (bvh, amc):
            db.delete(t["id"])
        with self.assertRaises(InvalidInput) as cm:
            db.upload(os.path.join(SAMPLE, "bvh", "07_01.bvh"), name="pyclient_bvh2",
                      body="plug-in-gait")
        self.assertEqual(cm.exception.code, "unknown_body")

    def test_body_over_the_limit_is_payload_too_large(self):
        # The service answers 413 and closes before the body is all sent: the client still
        # reads that answer instead of reporting a broken pipe.
        big = b"\0" * (BODY_LIMIT + (60 << 20))
        with self.assertRaises(PayloadTooLarge) as cm:
            db.upload(big, name="pyclient_big", format="c3d")
        self.assertEqual((cm.exception.status, cm.exception.code), (413, "body_too_large"))
        self.assertIsNone(db.find_take("pyclient_big"))

    def test_unknown_route_is_not_found(self):
        with self.assertRaises(NotFound):
            db.request("GET", "/v1/no-such-thing")

    def test_connection_failed(self):
        s = socket.socket()
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        s.close()  # nothing listens there now
        with self.assertRaises(ConnectionFailed) as cm:
            Client(f"http://127.0.0.1:{port}", timeout=5).model()
        e = cm.exception
        self.assertIsNone(e.status)
        self.assertIsInstance(e, ConnectionError)
        self.assertIsInstance(e, MocapdbError)
        self.assertIn(str(port), str(e))

    def test_base_url_must_be_http(self):
        for bad in ("127.0.0.1:8080", "ftp://host/", "http://"):
            with self.assertRaises(ValueError):
                Client(bad)
        # A trailing slash and an IPv6 literal are fine.
        self.assertEqual(Client(server.url + "/").health(), {"status": "alive"})
        port = server.url.rsplit(":", 1)[1]
        try:
            Client(f"http://[::1]:{port}", timeout=5).health()
        except ConnectionFailed:
            pass  # the server listens on 127.0.0.1 only: refused, but well-formed

    def test_error_for_maps_statuses(self):
        body = b'{"error": {"code": "timeout", "message": "busy"}}'
        e = error_for(503, body, {"retry-after": "2"})
        self.assertIsInstance(e, Busy)
        self.assertEqual((e.code, e.message, e.retry_after), ("timeout", "busy", 2.0))
        e = error_for(502, b"<html>bad gateway</html>")
        self.assertIsInstance(e, ServerError)
        self.assertEqual(e.code, "http_502")
        self.assertIn("bad gateway", e.message)
        self.assertIs(type(error_for(418, b"")), MocapdbError)
        self.assertIsInstance(error_for(400, body), InvalidInput)
        self.assertIsInstance(error_for(422, body), InvalidInput)

    def test_exports(self):
        for name in mocapdb_client.__all__:
            self.assertTrue(getattr(mocapdb_client, name).__doc__, name)
        public = [n for n in dir(Client) if not n.startswith("_")]
        for n in public:
            self.assertTrue(getattr(Client, n).__doc__, f"Client.{n} has no docstring")


class Packaging(unittest.TestCase):
    """`pip install ./clients/python` works without a package index (the in-tree stdlib
    backend, _build/mocapdb_build.py), and installs the package that the tests import."""

    def test_pip_installs_offline(self):
        import subprocess
        import sys

        if subprocess.run([sys.executable, "-m", "pip", "--version"],
                          capture_output=True).returncode != 0:
            self.skipTest(f"no pip for {sys.executable}")
        here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
        target = os.path.join(tmp, "site")
        env = dict(os.environ, PIP_NO_INDEX="1", PIP_DISABLE_PIP_VERSION_CHECK="1")
        env.pop("PYTHONPATH", None)
        out = subprocess.run(
            [sys.executable, "-m", "pip", "install", "--no-index", "--no-deps", "--target",
             target, here], capture_output=True, text=True, env=env, timeout=120)
        self.assertEqual(out.returncode, 0, out.stdout + out.stderr)
        check = subprocess.run(
            [sys.executable, "-c", "import mocapdb_client as m; print(m.__file__, m.__version__)"],
            capture_output=True, text=True, env=dict(env, PYTHONPATH=target), cwd=tmp,
            timeout=60)
        self.assertEqual(check.returncode, 0, check.stderr)
        path, version = check.stdout.split()
        self.assertTrue(path.startswith(target), path)
        self.assertEqual(version, mocapdb_client.__version__)
        self.assertTrue(os.path.isfile(os.path.join(os.path.dirname(path), "client.py")))
        self.assertTrue(any(d.startswith("mocapdb_client-") and d.endswith(".dist-info")
                            for d in os.listdir(target)))
        # The source tree is left as it was (no build/ or egg-info beside the package).
        self.assertFalse(os.path.exists(os.path.join(here, "build")))


class Calibrations(unittest.TestCase):
    """The calibration endpoints; skipped while the service does not have them."""

    def setUp(self):
        try:
            db.calibrations()
        except NotFound as e:
            if "no such route" in e.message:
                self.skipTest("this mocapdb has no /v1/calibrations yet")
            raise

    def test_calibrate_list_estimate_delete(self):
        q = take_id("02_05")
        cal = db.calibrate("pyclient-cal", take=q, start=0, stop=120)
        self.assertEqual(cal["name"], "pyclient-cal")
        listed = db.calibrations()
        self.assertIn("limit", listed)
        self.assertIn("pyclient-cal", [c["name"] for c in listed["calibrations"]])
        self.assertEqual(db.calibration("pyclient-cal")["name"], "pyclient-cal")
        m = db.model()
        few = m["principal_markers"] + m["root_markers"]
        f = db.frames(q, 0, 10)
        r = db.estimate(few, select_markers(f, few), calibration="pyclient-cal")
        self.assertEqual(len(r["frames"]), 10)
        with self.assertRaises(NotFound):
            db.estimate(few, select_markers(f, few), calibration="pyclient-none")
        db.delete_calibration("pyclient-cal")
        with self.assertRaises(NotFound):
            db.calibration("pyclient-cal")
        with self.assertRaises(NotFound):
            db.delete_calibration("pyclient-cal")

    def test_calibrate_from_frames(self):
        f = db.frames(take_id("07_12"), 0, 120)
        cal = db.calibrate("pyclient-offset", frames=f, method="offset")
        self.assertEqual(cal["name"], "pyclient-offset")
        with self.assertRaises(InvalidInput):
            db.calibrate("pyclient-badmethod", frames=f, method="no-such-method")
        anon = Client(server.url)
        with self.assertRaises(Unauthorized):
            anon.delete_calibration("pyclient-offset")
        db.delete_calibration("pyclient-offset")


if __name__ == "__main__":
    unittest.main()
