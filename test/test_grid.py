"""Drivable distances on occupancy grids: geodesics, routes, snapping, map files, bad maps."""

import numpy as np
import pytest

from nco2_ros import Problem, solve, SolveParams
import nco2_ros.maps.cache as cache_module
from nco2_ros.maps.cache import GeodesicCache
from nco2_ros.maps.geodesics import geodesics, source_fields
import nco2_ros.maps.grid as grid_module
from nco2_ros.maps.grid import DrivableGrid, GridSettings
from nco2_ros.maps.instance import map_instance, Moved
from nco2_ros.maps.occupancy import MapError, OccupancyMap
from nco2_ros.maps.orchard import orchard_map, orchard_sites
from nco2_ros.maps.polylines import densify, polyline_length

SETTINGS = GridSettings(robot_radius=0.3)


@pytest.fixture(scope='module')
def orchard():
    occupancy_map, alleys = orchard_map(30.0, 24.0, 0.1, 4.0, 0.6, 3.0)
    sites = orchard_sites(alleys, 10, 24.0, 3.0, seed=0)
    points = np.vstack([[1.0, 1.0], sites, [1.0, 1.5]])
    return occupancy_map, points


def blocked_cells_touched(grid, polyline):
    """Count the sample points along the route that fall in a blocked (inflated) cell."""
    touched = 0
    for a, b in zip(polyline[:-1], polyline[1:]):
        count = max(2, int(np.hypot(*(b - a)) / (grid.resolution / 20)))
        for t in np.linspace(0.0, 1.0, count):
            cell = grid.cell_of(a + t * (b - a))
            touched += cell is None or not grid.free[cell]
    return touched


def test_straight_line_plan_breaks_pf_on_the_ground_where_the_map_plan_meets_it(orchard):
    occupancy_map, points = orchard
    drivable = geodesics(DrivableGrid(occupancy_map, SETTINGS), points).distances
    rewards = np.concatenate([[0.0], np.ones(len(points) - 2), [0.0]])
    goal = len(points) - 1
    straight = Problem.from_coordinates(points, rewards, 0, goal, 60.0, 0.1)
    on_map = Problem(drivable, rewards, 0, goal, 60.0, 0.1)
    straight_plan = solve(straight, SolveParams(method='local'))
    assert straight_plan.meets_pf
    ground = on_map.cost_model.exceedance(on_map.path_distances(straight_plan.path), 60.0)
    assert ground > 0.2  # the straight-line plan is several times riskier than P_f
    map_plan = solve(on_map, SolveParams(method='local'))
    assert map_plan.meets_pf and map_plan.failure <= 0.1
    assert map_plan.reward >= 2.0


def test_routes_stay_in_free_space_and_match_the_fine_grid_geodesic(orchard, monkeypatch):
    occupancy_map, points = orchard
    grid = DrivableGrid(occupancy_map, SETTINGS)
    coarse = geodesics(grid, points)
    for a in range(len(points)):
        for b in range(len(points)):
            if a == b:
                continue
            route = coarse.route(a, b)
            assert np.allclose(route[0], points[a]) and np.allclose(route[-1], points[b])
            assert polyline_length(route) == pytest.approx(coarse.distances[a, b], rel=1e-9)
            assert blocked_cells_touched(grid, route) == 0
    # The lattice of this small map is the cell grid itself; force 2 x 2 blocks and compare.
    monkeypatch.setattr(grid_module, 'LATTICE_NODES', grid.num_nodes // 4 + 1)
    blocky = DrivableGrid(occupancy_map, SETTINGS)
    assert blocky.block == 2
    approx = geodesics(blocky, points)
    legs = ~np.eye(len(points), dtype=bool)
    relative = np.abs(approx.distances - coarse.distances)[legs] / coarse.distances[legs]
    assert relative.max() <= 0.02
    for a, b in ((0, 3), (4, 7), (9, 11)):
        assert blocked_cells_touched(blocky, approx.route(a, b)) == 0


def test_geodesic_is_longer_than_the_straight_line_across_rows(orchard):
    occupancy_map, _ = orchard
    grid = DrivableGrid(occupancy_map, SETTINGS)
    # Two points in neighbouring alleys, mid-row: the robot must go round the headland.
    found = geodesics(grid, [[6.0, 12.0], [10.0, 12.0]]).distances[0, 1]
    assert 4.0 * 3 < found < 4.0 + 2 * 9.0 + 1.0


def test_points_in_obstacles_snap_or_are_unreachable(orchard):
    occupancy_map, _ = orchard
    grid = DrivableGrid(occupancy_map, SETTINGS)
    position, note = grid.snap([4.0, 12.0])  # on a tree row, 0.6 m from drivable space
    assert position is None and 'inside an obstacle' in note
    wide = DrivableGrid(occupancy_map, GridSettings(robot_radius=0.3, snap_tolerance=1.0))
    position, note = wide.snap([4.0, 12.0])
    assert position is not None and 'snapped' in note and wide.free[wide.cell_of(position)]
    assert grid.snap([-5.0, 0.0]) == (None, 'outside the map')
    found = geodesics(grid, [[1.0, 1.0], [4.0, 12.0], [2.0, 2.0]])
    assert np.isinf(found.distances[1]).all() and np.isinf(found.distances[:, 1]).all()
    assert np.isfinite(found.distances[0, 2])


def test_disconnected_regions_are_unreachable_not_finite():
    occupancy = np.zeros((40, 60), dtype=np.int8)
    occupancy[:, 28:32] = 100  # a wall from edge to edge
    grid = DrivableGrid(OccupancyMap(occupancy, 0.1, (0.0, 0.0)), GridSettings())
    found = geodesics(grid, [[1.0, 2.0], [5.0, 2.0], [1.5, 3.0]])
    assert np.isinf(found.distances[0, 1]) and np.isfinite(found.distances[0, 2])


def test_unknown_cells_are_blocked_unless_unknown_is_free():
    occupancy = np.zeros((20, 60), dtype=np.int8)
    occupancy[:, 20:40] = -1
    occupancy_map = OccupancyMap(occupancy, 0.1, (0.0, 0.0))
    points = [[0.5, 1.0], [5.5, 1.0]]
    assert np.isinf(geodesics(DrivableGrid(occupancy_map), points).distances[0, 1])
    free = DrivableGrid(occupancy_map, GridSettings(unknown_is_free=True))
    assert geodesics(free, points).distances[0, 1] == pytest.approx(5.0, abs=0.2)


def test_map_server_files_round_trip(tmp_path, orchard):
    occupancy_map, _ = orchard
    path = occupancy_map.save(tmp_path / 'orchard.yaml')
    loaded = OccupancyMap.load(path)
    assert loaded.resolution == occupancy_map.resolution and loaded.origin == (0.0, 0.0)
    assert np.array_equal(loaded.occupancy, occupancy_map.occupancy)
    (tmp_path / 'rotated.yaml').write_text(
        'image: orchard.pgm\nresolution: 0.1\norigin: [0.0, 0.0, 0.5]\n')
    with pytest.raises(MapError, match='rotated'):
        OccupancyMap.load(tmp_path / 'rotated.yaml')
    (tmp_path / 'missing.yaml').write_text('image: none.pgm\nresolution: 0.1\norigin: [0, 0, 0]\n')
    with pytest.raises(MapError, match='cannot read'):
        OccupancyMap.load(tmp_path / 'missing.yaml')


@pytest.mark.parametrize('build, message', [
    (lambda: OccupancyMap(np.zeros((2, 2), np.int8), 0.0, (0.0, 0.0)), 'resolution'),
    (lambda: OccupancyMap(np.zeros((2, 2), np.int8), float('nan'), (0.0, 0.0)), 'resolution'),
    (lambda: OccupancyMap(np.zeros((2, 2), np.int8), 0.1, (float('inf'), 0.0)), 'origin'),
    (lambda: OccupancyMap.from_flat([0] * 5, 2, 2, 0.1, (0.0, 0.0)), 'width x height'),
    (lambda: OccupancyMap(np.full((2, 2), 101), 0.1, (0.0, 0.0)), 'occupancy values'),
    (lambda: DrivableGrid(OccupancyMap(np.full((4, 4), 100, np.int8), 0.1, (0.0, 0.0))),
     'every cell'),
    (lambda: DrivableGrid(OccupancyMap(np.zeros((4, 4), np.int8), 0.1, (0.0, 0.0)),
                          GridSettings(max_cells=10)), 'max_map_cells'),
])
def test_bad_maps_are_refused_with_a_reason(build, message):
    with pytest.raises(MapError, match=message):
        build()


def test_cache_computes_each_site_field_once(orchard):
    occupancy_map, points = orchard
    cache = GeodesicCache()
    grid = cache.grid(occupancy_map, SETTINGS)
    first = cache.geodesics(grid, points[0], points[1:])
    assert cache.computed == len(points) - 1
    moved = cache.geodesics(grid, points[0] + [0.5, 0.3], points[1:])
    assert cache.computed == len(points) - 1  # only the robot moved: no new search
    direct = geodesics(grid, np.vstack([points[0] + [0.5, 0.3], points[1:]]))
    assert np.allclose(moved.distances, direct.distances)
    assert first.distances[0, 1] != moved.distances[0, 1]
    assert cache.grid(occupancy_map, SETTINGS) is grid
    assert cache.grid(occupancy_map, GridSettings(robot_radius=0.2)) is not grid


def test_cache_keys_on_the_map_content_not_the_object(orchard):
    occupancy_map, points = orchard
    cache = GeodesicCache()
    grid = cache.grid(occupancy_map, SETTINGS)
    first = cache.geodesics(grid, points[0], points[1:])
    computed = cache.computed
    republished = OccupancyMap(occupancy_map.occupancy.copy(), occupancy_map.resolution,
                               occupancy_map.origin, occupancy_map.frame_id)
    assert republished is not occupancy_map and republished.digest == occupancy_map.digest
    assert cache.grid(republished, SETTINGS) is grid
    again = cache.geodesics(grid, points[0], points[1:])
    assert cache.computed == computed and np.array_equal(again.distances, first.distances)
    changed = occupancy_map.occupancy.copy()
    changed[0, 0] = 100
    rebuilt = OccupancyMap(changed, occupancy_map.resolution, occupancy_map.origin)
    assert rebuilt.digest != occupancy_map.digest
    assert cache.grid(rebuilt, SETTINGS) is not grid
    cache.geodesics(cache.grid(rebuilt, SETTINGS), points[0], points[1:])
    assert cache.computed == computed + len(points) - 1
    for other in (OccupancyMap(occupancy_map.occupancy, 0.2, occupancy_map.origin),
                  OccupancyMap(occupancy_map.occupancy, 0.1, (1.0, 0.0)),
                  OccupancyMap(occupancy_map.occupancy, 0.1, (0.0, 0.0), 'odom')):
        assert other.digest != occupancy_map.digest


def edge_distance(grid, xy):
    """Distance of points (k, 2) to the nearest edge of the grid's map, in meters."""
    height, width = np.array(grid.free.shape) * grid.resolution
    low = xy - grid.origin
    return np.minimum(low, [width, height] - low).min(axis=1)


def test_no_drivable_centre_is_within_robot_radius_of_the_map_edge():
    grid = DrivableGrid(OccupancyMap(np.zeros((20, 30), np.int8), 0.1, (-1.0, 2.0)),
                        GridSettings(robot_radius=0.27))
    # Centres 0.25 m from the edge are blocked, 0.35 m free (a ring of outside cells would
    # have freed the 0.25 m ones: their centres are 0.3 m from those of the outside cells).
    rows, cols = np.nonzero(grid.free)
    assert (rows.min(), rows.max(), cols.min(), cols.max()) == (3, 16, 3, 26)
    assert grid.free[3:17, 3:27].all()
    free = DrivableGrid(grid.map, GridSettings(robot_radius=0.27, outside_is_occupied=False))
    assert free.free.all()


def test_routes_keep_robot_radius_from_the_map_edge_unless_outside_is_free():
    occupancy = np.zeros((40, 60), dtype=np.int8)
    occupancy[8:, 28:32] = 100  # a wall from the top edge: the way round runs along the bottom
    occupancy_map = OccupancyMap(occupancy, 0.1, (0.0, 0.0))
    points = [[0.15, 0.15], [5.85, 0.15], [1.0, 3.0]]
    grid = DrivableGrid(occupancy_map, GridSettings(robot_radius=0.3))
    instance = map_instance(grid, points, [0.0, 0.0, 1.0], 0, 1, 20.0, 0.1)
    route = densify(instance.route([0, 1, 2]), 0.01)
    assert edge_distance(grid, route).min() > 0.3
    assert blocked_cells_touched(grid, route) == 0
    assert [m.index for m in instance.moved] == [0, 1]
    assert instance.moved[0] == Moved(0, (0.15, 0.15), pytest.approx((0.35, 0.35)),
                                      pytest.approx(0.2 * 2 ** 0.5))
    outside_free = DrivableGrid(occupancy_map,
                                GridSettings(robot_radius=0.3, outside_is_occupied=False))
    before = map_instance(outside_free, points, [0.0, 0.0, 1.0], 0, 1, 20.0, 0.1)
    route = densify(before.route([0, 1, 2]), 0.01)
    assert edge_distance(outside_free, route).min() == pytest.approx(0.15)
    assert before.moved == []


def test_map_instance_says_why_each_point_is_left_out_and_which_it_moved():
    occupancy = np.zeros((40, 80), dtype=np.int8)
    occupancy[:, 38:42] = 100  # a wall from edge to edge: the east half is another region
    occupancy[15:25, 10:30] = 100  # a block in the west half
    grid = DrivableGrid(OccupancyMap(occupancy, 0.1, (0.0, 0.0)), GridSettings(robot_radius=0.2))
    points = [[0.5, 0.5], [-1.0, 1.0], [2.0, 2.0], [6.0, 2.0], [0.5, 3.5], [3.0, 3.5],
              [2.0, 1.45]]
    instance = map_instance(grid, points, np.ones(7), 0, 4, 50.0, 0.1)
    assert instance.unreachable == [1, 2, 3] and instance.vertices == [0, 5, 6, 4]
    assert instance.reasons == {
        1: 'outside the map',
        2: 'inside an obstacle, 0.75 m from the nearest drivable cell (snap_tolerance 0.5 m)',
        3: 'no drivable way from the start'}
    [moved] = instance.moved  # the block's inflation covers point 6
    assert moved.index == 6 and moved.source == (2.0, 1.45)
    assert moved.position == pytest.approx((2.05, 1.25))
    assert moved.distance == pytest.approx(np.hypot(0.05, 0.2))
    named = map_instance(grid, [[0.5, 0.5], [6.0, 2.0], [0.5, 3.5]], np.ones(3), 0, 2, 50.0,
                         0.1, names=('robot', 'depot'))
    assert named.reasons == {1: 'no drivable way from the robot'}


def test_distance_from_a_new_point_matches_the_pairwise_geodesics(orchard):
    occupancy_map, points = orchard
    grid = DrivableGrid(occupancy_map, SETTINGS)
    found = geodesics(grid, points)
    # A robot that moved, far from the sites and close to one (joined straight there).
    for robot in ([2.0, 1.0], points[3] + [0.0, 0.5], [15.0, 1.2]):
        pairwise = geodesics(grid, np.vstack([robot, points])).distances[0, 1:]
        looked_up = [found.distance_from(robot, b) for b in range(1, len(points))]
        np.testing.assert_allclose(looked_up, pairwise[1:], rtol=1e-12)
    assert found.distance_from([4.0, 12.0], 1) == np.inf  # inside a tree row


@pytest.fixture(scope='module')
def field_of_sites():
    occupancy_map, alleys = orchard_map(40.0, 30.0, 0.1, 4.0, 0.6, 3.0)
    sites = orchard_sites(alleys, 120, 30.0, 3.0, seed=2)
    return occupancy_map, np.vstack([[1.0, 1.0], sites, [1.0, 1.5]])


def test_many_boxes_are_checked_as_one_at_a_time(field_of_sites):
    occupancy_map, _ = field_of_sites
    grid = DrivableGrid(occupancy_map, SETTINGS)
    rng = np.random.default_rng(0)
    a, b = rng.uniform(-1.0, 41.0, (300, 2)), rng.uniform(-1.0, 31.0, (300, 2))
    b = a + (b - a) * rng.uniform(0.0, 0.2, (300, 1))  # short and long, some off the map

    def slow(p, q):
        low = np.floor((np.minimum(p, q) - grid.origin) / grid.resolution).astype(int)
        high = np.floor((np.maximum(p, q) - grid.origin) / grid.resolution).astype(int)
        height, width = grid.free.shape
        if low.min() < 0 or high[0] >= width or high[1] >= height:
            return False
        return bool(grid.free[low[1]:high[1] + 1, low[0]:high[0] + 1].all())

    expected = [slow(p, q) for p, q in zip(a, b)]
    assert list(grid.boxes_free(a, b)) == expected and any(expected) and not all(expected)


def test_a_bounded_field_is_the_whole_field_within_its_reach(field_of_sites):
    occupancy_map, points = field_of_sites
    grid = DrivableGrid(occupancy_map, SETTINGS)
    joints = [grid.join(p) for p in points[1:6]]
    whole = source_fields(grid, joints)
    bounded = source_fields(grid, joints, np.full(len(joints), 6.0))
    for full, near in zip(whole, bounded):
        inside = np.flatnonzero(full.distance <= 6.0)
        assert np.array_equal(near.nodes, inside) and near.reach == 6.0
        np.testing.assert_allclose(near.at(inside), full.distance[inside], rtol=1e-12)
        outside = np.flatnonzero(full.distance > 6.0)[:50]
        assert np.isinf(near.at(outside)).all()


def test_large_site_sets_get_neighbour_fields_and_hubs(field_of_sites, monkeypatch):
    occupancy_map, points = field_of_sites
    grid = DrivableGrid(occupancy_map, SETTINGS)
    exact = geodesics(grid, points)  # every field whole
    monkeypatch.setattr(cache_module, 'DENSE_FIELDS', 20)
    cache = GeodesicCache()
    found = cache.geodesics(grid, points[0], points[1:])
    bounded = [f for f in found.fields if f is not None and f.nodes is not None]
    assert len(found.hubs) == cache_module.HUBS + 1 and len(bounded) == len(points) - 10
    d, e = found.distances, exact.distances
    assert not d.flags.writeable and np.array_equal(d, d.T)
    through = found.via >= 0
    # Pairs a field reached are the geodesic; the others the route through the best hub.
    np.testing.assert_allclose(d[~through], e[~through], rtol=1e-9)
    # (a straight leg to a hub can beat the lattice's own detour via block centres)
    assert through.any() and np.all(d[through] >= 0.97 * e[through])
    for i, j in np.argwhere(through)[:5]:
        h = found.via[i, j]
        assert d[i, j] == pytest.approx(d[i, h] + d[h, j])
    rng = np.random.default_rng(1)
    for i, j in rng.integers(0, len(points), (30, 2)):
        if i != j:
            route = found.route(int(i), int(j))
            assert polyline_length(route) == pytest.approx(d[i, j], rel=1e-9)
            assert blocked_cells_touched(grid, route) == 0
    # Each site reaches its neighbours: the nearest few by geodesic are read, not via hubs.
    nearest = np.argsort(e[1:-1, 1:-1], axis=1)[:, 1:6] + 1
    assert (found.via[np.arange(1, len(points) - 1)[:, None], nearest] < 0).mean() > 0.95
    # The robot moves: its row only, as a fresh computation gives it.
    computed = cache.computed
    moved = cache.geodesics(grid, points[0] + [0.4, 0.3], points[1:])
    assert cache.computed == computed
    fresh = GeodesicCache().geodesics(grid, points[0] + [0.4, 0.3], points[1:])
    np.testing.assert_allclose(moved.distances, fresh.distances, rtol=1e-12)
    assert np.array_equal(moved.via, fresh.via) and moved.direct == fresh.direct
    target = int(np.argmax(moved.distances[0]))
    assert moved.distance_from(points[0] + [0.4, 0.3], target) == pytest.approx(
        moved.distances[0, target])
    instance = map_instance(grid, moved_points := np.vstack([points[0] + [0.4, 0.3],
                                                            points[1:]]),
                            np.ones(len(points)), 0, len(points) - 1, 60.0, 0.1, found=moved)
    assert instance.problem.distances is moved.distances  # every point kept: no copy
    assert len(moved_points) == instance.problem.num_vertices
