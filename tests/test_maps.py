"""Courses from ROS map_server occupancy maps: walls drawn into small grids made here."""

import math
import re

import numpy as np
import pytest

import wfjax
from wfjax.sim import course as _course

pytest.importorskip("skimage", reason="course.map needs the maps extra (scikit-image)")
pytest.importorskip("yaml", reason="course.map needs the maps extra (PyYAML)")
from PIL import Image  # noqa: E402  (matplotlib's dependency)

L_ROOM = np.array([(0, 0), (200, 0), (200, 100), (100, 100), (100, 200), (0, 200)], dtype=np.float64)
RES = 2.0  # cm per cell
FREE, OCCUPIED, UNKNOWN = 254, 0, 205  # map_saver's grey levels (negate 0)


def draw(rooms, obstacles=(), size=(140, 140), origin=(-30.0, -20.0), thickness=10.0):
    """(H, W) uint8 image, row 0 on top, of free polygons ``rooms`` with walls ``thickness`` cm
    thick around them and occupied polygons ``obstacles``, unknown elsewhere; cell centres
    decide (local frame: the image's lower-left corner at ``origin``, cm)."""
    h, w = size
    cols, rows = np.meshgrid(np.arange(w), np.arange(h))
    xy = np.stack([origin[0] + (cols + 0.5) * RES, origin[1] + (h - 1 - rows + 0.5) * RES], -1).reshape(-1, 2)
    inside = np.array([any(_course.point_in_polygon(p, room) for room in rooms) for p in xy])
    blocked = np.array([any(_course.point_in_polygon(p, ob) for ob in obstacles) for p in xy])
    walls = np.concatenate([_course.polygon_walls(np.asarray(r, float)) for r in rooms])
    near = _course.point_segment_distance(xy, walls).min(axis=1) < thickness
    img = np.where(inside & ~blocked, FREE, np.where(near | blocked, OCCUPIED, UNKNOWN))
    return img.reshape(h, w).astype(np.uint8)


def write_map(folder, img, origin=(-30.0, -20.0), yaw=0.0, negate=0, name="lab", suffix="pgm", **override):
    """A map_server YAML + image in ``folder``; returns the YAML path."""
    if negate:
        img = 255 - img
    Image.fromarray(img).save(folder / f"{name}.{suffix}")
    keys = {
        "image": f"{name}.{suffix}",
        "resolution": RES / 100,
        "origin": f"[{origin[0] / 100}, {origin[1] / 100}, {yaw}]",
        "negate": negate,
        "occupied_thresh": 0.65,
        "free_thresh": 0.196,
        **override,
    }
    path = folder / f"{name}.yaml"
    path.write_text("".join(f"{k}: {v}\n" for k, v in keys.items() if v is not None))
    return path


def hausdorff(walls_a, walls_b, spacing=0.25):
    """Largest distance from a point on one set of segments to the other set, cm (sampled)."""

    def sample(walls):
        return np.concatenate(
            [np.linspace(a, b, max(2, int(np.linalg.norm(b - a) / spacing) + 1)) for a, b in walls]
        )

    def one_way(a, b):
        return _course.point_segment_distance(sample(a), b).min(axis=1).max()

    return max(one_way(walls_a, walls_b), one_way(walls_b, walls_a))


def rotate(points, yaw, about):
    c, s = math.cos(yaw), math.sin(yaw)
    return about + (points - about) @ np.array([[c, s], [-s, c]])


@pytest.mark.parametrize(
    ("negate", "origin", "yaw", "suffix"),
    [(0, (-30.0, -20.0), 0.0, "pgm"), (1, (-30.0, -20.0), 0.0, "png"), (0, (-136.0, 52.0), 0.4, "pgm")],
)
def test_l_room_map_gives_the_drawn_walls_within_one_cell(tmp_path, negate, origin, yaw, suffix):
    img = draw([L_ROOM - L_ROOM.min(0)], origin=(-30.0, -20.0))  # drawn in the image's own frame
    path = write_map(tmp_path, img, origin=origin, yaw=yaw, negate=negate, suffix=suffix)
    # where the drawn room lies in the map's frame: shifted by the origin, turned by its yaw
    drawn = rotate(L_ROOM + np.subtract(origin, (-30.0, -20.0)), yaw, np.asarray(origin))
    start_xy = rotate(np.array([50.0, 20.0]) + np.subtract(origin, (-30.0, -20.0)), yaw, np.asarray(origin))
    course = wfjax.CourseConfig(map=str(path), start=(*start_xy, yaw))
    geo = course.geometry()
    assert course.preset == "map" and geo.closed
    assert hausdorff(geo.walls, _course.polygon_walls(drawn)) <= RES  # within one cell
    followed = geo.walls[geo.followed, 0]
    assert _course.signed_area(followed) > 0  # counter-clockwise: the wall on the robot's right
    assert len(geo.walls) == len(geo.followed) == 6  # the chamfered corners simplified away


def test_the_followed_wall_is_the_boundary_nearest_the_start(tmp_path):
    room = np.array([(0, 0), (200, 0), (200, 200), (0, 200)], dtype=np.float64)
    pillar = np.array([(120, 120), (160, 120), (160, 160), (120, 160)], dtype=np.float64)
    path = write_map(tmp_path, draw([room], [pillar], size=(130, 130)))
    by_wall = wfjax.CourseConfig(map=str(path), start=(60.0, 20.0, 0.0)).geometry()
    by_pillar = wfjax.CourseConfig(map=str(path), start=(140.0, 100.0, math.pi)).geometry()
    assert len(by_wall.walls) == len(by_pillar.walls) == 8  # both loops are walls either way
    outline, pillar_loop = by_wall.walls[by_wall.followed], by_pillar.walls[by_pillar.followed]
    assert hausdorff(outline, _course.polygon_walls(room)) <= RES
    assert hausdorff(pillar_loop, _course.polygon_walls(pillar)) <= RES
    # free space on the left: the outline counter-clockwise, an obstacle clockwise
    assert _course.signed_area(outline[:, 0]) > 0 > _course.signed_area(pillar_loop[:, 0])
    # the arc length starts at the wall beside the start
    assert _course.point_segment_distance(np.array([[140.0, 100.0]]), pillar_loop)[0].argmin() == 0


def test_a_map_course_is_scored_like_the_same_walls_typed_in(tmp_path):
    path = write_map(tmp_path, draw([L_ROOM], size=(140, 140)))
    cfg = wfjax.TuneConfig(course=wfjax.CourseConfig(map=str(path), start=(50.0, 20.0, 0.0)))
    walls = cfg.geometry.walls
    typed = wfjax.TuneConfig(
        course=wfjax.CourseConfig(
            preset="custom", polygon=tuple(map(tuple, walls[:, 0])), start=(50.0, 20.0, 0.0)
        )
    )
    gains = np.array([[0.3, 0.0, 0.3], [0.6, 0.05, 0.4]])
    np.testing.assert_array_equal(wfjax.evaluate(gains, cfg), wfjax.evaluate(gains, typed))


def test_relative_map_path_is_relative_to_the_config_file(tmp_path, monkeypatch):
    (tmp_path / "maps").mkdir()
    write_map(tmp_path / "maps", draw([L_ROOM]))
    toml = tmp_path / "tune.toml"
    toml.write_text('[course]\nmap = "maps/lab.yaml"\nstart = [50.0, 20.0, 0.0]\n')
    monkeypatch.chdir("/")
    cfg = wfjax.load_config(toml)
    assert cfg.course.map == str(tmp_path / "maps" / "lab.yaml")
    assert wfjax.TuneConfig.from_dict(cfg.to_dict()) == cfg  # saved with the absolute path


def test_map_errors_are_one_line_naming_the_problem(tmp_path):
    path = write_map(tmp_path, draw([L_ROOM]))

    def error(**course):
        with pytest.raises(ValueError) as info:
            wfjax.CourseConfig(**course)
        message = str(info.value)
        assert "\n" not in message
        return message

    assert "in an occupied cell" in error(map=str(path), start=(-4.0, 50.0, 0.0))
    assert "in an unknown cell" in error(map=str(path), start=(150.0, 150.0, 0.0))
    assert "must lie inside the map" in error(map=str(path), start=(900.0, 50.0, 0.0))
    assert "course.start=None is invalid: must be given" in error(map=str(path))
    assert "course.preset='corridor' is invalid" in error(map=str(path), preset="corridor", start=(50, 20, 0))
    assert "course.map=None is invalid" in error(preset="map")
    assert "course.map_tolerance=-1.0 is invalid" in error(
        map=str(path), start=(50, 20, 0), map_tolerance=-1.0
    )
    # a room whose free space runs off the map's edge is not closed
    open_room = draw([L_ROOM])
    open_room[60:80, 0:20] = FREE  # a corridor from the room to the left edge
    open_room[60:80, 20:40] = FREE
    leaky = write_map(tmp_path, open_room, name="leaky")
    assert "the free space around it is not closed" in error(map=str(leaky), start=(50.0, 20.0, 0.0))
    # the YAML itself
    bad = write_map(tmp_path, draw([L_ROOM]), name="bad", resolution=-0.02)
    assert "bad.yaml: resolution=-0.02 is invalid" in error(map=str(bad), start=(50, 20, 0))
    bad = write_map(tmp_path, draw([L_ROOM]), name="nokey", free_thresh=None)
    assert "not a map_server map: no free_thresh" in error(map=str(bad), start=(50, 20, 0))
    bad = write_map(tmp_path, draw([L_ROOM]), name="thresh", free_thresh=0.9)
    assert "free_thresh=0.9 is invalid: must be <= occupied_thresh" in error(map=str(bad), start=(50, 20, 0))
    bad = write_map(tmp_path, draw([L_ROOM]), name="raw", mode="raw")
    assert "mode='raw' is invalid" in error(map=str(bad), start=(50, 20, 0))
    (tmp_path / "list.yaml").write_text("- 1\n- 2\n")
    assert "a YAML list, not a mapping" in error(map=str(tmp_path / "list.yaml"), start=(50, 20, 0))
    (tmp_path / "noimage.yaml").write_text(path.read_text().replace("lab.pgm", "gone.pgm"))
    with pytest.raises(FileNotFoundError, match="image file not found"):
        wfjax.CourseConfig(map=str(tmp_path / "noimage.yaml"), start=(50, 20, 0))
    with pytest.raises(FileNotFoundError):
        wfjax.CourseConfig(map=str(tmp_path / "nothing.yaml"), start=(50, 20, 0))


def test_the_map_is_drawn_under_the_path(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    from wfjax import plotting

    path = write_map(tmp_path, draw([L_ROOM]), origin=(-50.0, 10.0), yaw=0.2)
    cfg = wfjax.TuneConfig(course=wfjax.CourseConfig(map=str(path), start=(30.0, 60.0, 0.2)))
    occ = plotting.course_map(cfg)
    assert occ.shape == (140, 140) and occ.resolution == RES
    ax = plotting.plot_path(wfjax.simulate((0.3, 0.0, 0.3), cfg), occupancy=occ)
    (image,) = ax.images
    # drawn in the map's frame: the image's lower-left corner at the origin, turned by the yaw
    corner = image.get_transform().transform([(0.0, 0.0)]) - ax.transData.transform([(-50.0, 10.0)])
    np.testing.assert_allclose(corner, 0.0, atol=1e-6)
    assert ax.get_xlim()[0] <= -50.0 + 1e-6 and ax.get_ylim()[0] <= 10.0 + 1e-6  # the whole map in view
    assert plotting.course_map(wfjax.TuneConfig()) is None


def test_simulate_with_a_map_config_draws_the_map(tmp_path, capsys, monkeypatch):
    from wfjax import cli, plotting

    write_map(tmp_path, draw([L_ROOM]))
    (tmp_path / "lab.toml").write_text('[course]\nmap = "lab.yaml"\nstart = [50.0, 20.0, 0.0]\n')
    drawn = []
    real = plotting.plot_path
    monkeypatch.setattr(
        plotting, "plot_path", lambda *a, **k: drawn.append(k.get("occupancy")) or real(*a, **k)
    )
    code = cli.main(["simulate", "--config", str(tmp_path / "lab.toml"), "--out", str(tmp_path / "sim")])
    out, err = capsys.readouterr()
    assert code == 0, err
    assert out.startswith("map, ") and (tmp_path / "sim" / "path.png").stat().st_size > 0
    assert drawn and drawn[0] is not None and drawn[0].path == str(tmp_path / "lab.yaml")


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ({"origin": "[0.0, 0.0]"}, "origin=[0.0, 0.0] is invalid: must be [x m, y m, yaw rad]"),
        ({"negate": 2}, "negate=2 is invalid: must be 0 or 1"),
        ({"image": 7}, "image=7 is invalid: must be a file name"),
        ({"occupied_thresh": 1.5}, "occupied_thresh=1.5 is invalid: must be a finite number in [0.0, 1.0]"),
    ],
)
def test_map_yaml_values_are_checked(tmp_path, override, message):
    path = write_map(tmp_path, draw([L_ROOM]))
    lines = [line for line in path.read_text().splitlines() if line.split(":")[0] not in override]
    path.write_text("\n".join([*lines, *(f"{k}: {v}" for k, v in override.items())]) + "\n")
    with pytest.raises(ValueError, match=re.escape(message)):
        wfjax.CourseConfig(map=str(path), start=(50.0, 20.0, 0.0))


def test_unreadable_tiny_and_malformed_maps(tmp_path):
    path = write_map(tmp_path, draw([L_ROOM]))
    (tmp_path / "lab.pgm").write_text("not an image")
    with pytest.raises(ValueError, match="lab.pgm cannot be read"):
        wfjax.CourseConfig(map=str(path), start=(50.0, 20.0, 0.0))
    tiny = write_map(tmp_path, np.full((2, 2), FREE, np.uint8), name="tiny")
    with pytest.raises(ValueError, match="must be an image of at least 3 x 3 cells"):
        wfjax.CourseConfig(map=str(tiny), start=(0.0, 0.0, 0.0))
    (tmp_path / "broken.yaml").write_text("image: [unclosed\n")
    with pytest.raises(ValueError, match="broken.yaml: not valid YAML"):
        wfjax.CourseConfig(map=str(tmp_path / "broken.yaml"), start=(0.0, 0.0, 0.0))
