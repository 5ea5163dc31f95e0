"""Tests for the subgoal relation tree (ldsc_jax/tree.py) and the shipped trees."""

import copy
import json
import re

import numpy as np
import pytest

from ldsc_jax.tree import (
    FORMAT_VERSION,
    MapSubgoals,
    SubgoalTree,
    TreeError,
    builtin_tree_path,
    load_tree,
    parse_tree,
    save_tree,
)

MAPS = {
    "u_maze": MapSubgoals(("goal",), {}, "goal"),
    "key_room": MapSubgoals(("key", "door"), {"door": ("key",)}, "door"),
    "far_key": MapSubgoals(("key", "door"), {"door": ("key",)}, "door"),
    "point_maze": MapSubgoals(("key", "remote", "door"),
                              {"remote": ("key",), "door": ("key", "remote")}, "door"),
    "four_rooms": MapSubgoals(("key", "lock"), {"lock": ("key",)}, "lock"),
    "e_maze": MapSubgoals(("key1", "key2", "goal"), {"goal": ("key1", "key2")}, "goal"),
    "tunnel": MapSubgoals(("checkpoint", "key1", "key2", "goal"),
                          {"key1": ("checkpoint",), "key2": ("checkpoint",),
                           "goal": ("checkpoint", "key1")}, "goal"),
}


def shipped(map_name: str) -> SubgoalTree:
    return load_tree(builtin_tree_path(map_name), MAPS[map_name], expected_map=map_name)


def point_maze_obj(*plans):
    return {
        "format": FORMAT_VERSION,
        "map": "point_maze",
        "subgoals": {"retrieve key (green ball)": "key", "switch on the remote": "remote",
                     "go to the door": "door"},
        "tasks": [{"instruction": "key, remote, door",
                   "plans": [list(p) for p in plans] or [["key", "remote", "door"]]}],
    }


def mask(*flags):
    return sum(int(f) << i for i, f in enumerate(flags))


# --------------------------------------------------------------------------- shipped trees


@pytest.mark.parametrize("map_name", sorted(MAPS))
def test_shipped_tree_loads(map_name):
    tree = shipped(map_name)
    ms = MAPS[map_name]
    assert tree.map_name == map_name
    assert tree.nodes[0] == frozenset()
    assert len(tree.instructions) == 1 and tree.instructions[0]
    assert all(plan[-1] == ms.final for plan in tree.plans)
    for i in tree.final_nodes:
        assert tree.children_of(i) == ()
    arrays = tree.to_arrays()
    assert arrays.node_achieved.shape == (tree.n_nodes, len(ms.names))
    assert arrays.node_of_mask.shape == (2 ** len(ms.names),)
    assert int(arrays.n_nodes) == tree.n_nodes
    assert arrays.node_valid.all()
    assert tree.describe().count("\n") >= tree.n_nodes


def test_point_maze_is_a_chain():
    tree = shipped("point_maze")
    assert tree.plans == (("key", "remote", "door"),)
    assert tree.nodes == (frozenset(), frozenset({"key"}), frozenset({"key", "remote"}),
                          frozenset({"key", "remote", "door"}))
    assert [tuple(e) for e in tree.edges] == [(0, "key", 1), (1, "remote", 2), (2, "door", 3)]
    assert tree.final_nodes == (3,)


def test_four_rooms_uses_paper_phrases():
    tree = shipped("four_rooms")
    assert tree.tasks[0].written == (("retrieve key", "reach the lock"),)
    assert tree.plans == (("key", "lock"),)


def test_e_maze_orders_share_the_both_keys_node():
    tree = shipped("e_maze")
    assert tree.plans == (("key1", "key2", "goal"), ("key2", "key1", "goal"))
    both = tree.node_index({"key1", "key2"})
    assert both >= 0
    parents = tree.parents_of(both)
    assert {tree.nodes[e.parent] for e in parents} == {frozenset({"key1"}), frozenset({"key2"})}
    assert {e.subgoal for e in parents} == {"key1", "key2"}
    children = tree.children_of(both)
    assert [e.subgoal for e in children] == ["goal"]
    assert tree.nodes[children[0].child] == frozenset({"key1", "key2", "goal"})
    assert tree.n_nodes == 5 and len(tree.edges) == 5
    arrays = tree.to_arrays()
    assert arrays.children[0].tolist() == [True, True, False]
    assert arrays.children[both].tolist() == [False, False, True]


def test_tunnel_structure_by_hand():
    tree = shipped("tunnel")
    C, K1, K2, G = "checkpoint", "key1", "key2", "goal"
    assert tree.plans == ((C, K1, G), (C, K1, K2, G), (C, K2, K1, G))
    expected_nodes = (
        frozenset(),                 # 0 root
        frozenset({C}),              # 1
        frozenset({C, K1}),          # 2
        frozenset({C, K2}),          # 3
        frozenset({C, K1, G}),       # 4 final (key2 skipped)
        frozenset({C, K1, K2}),      # 5 shared by plans 1 and 2
        frozenset({C, K1, K2, G}),   # 6 final
    )
    assert tree.nodes == expected_nodes
    assert sorted(tuple(e) for e in tree.edges) == sorted([
        (0, C, 1), (1, K1, 2), (1, K2, 3), (2, G, 4), (2, K2, 5), (3, K1, 5), (5, G, 6),
    ])
    assert tree.final_nodes == (4, 6)
    a = tree.to_arrays()
    # columns: checkpoint, key1, key2, goal
    assert a.node_achieved.astype(int).tolist() == [
        [0, 0, 0, 0], [1, 0, 0, 0], [1, 1, 0, 0], [1, 0, 1, 0],
        [1, 1, 0, 1], [1, 1, 1, 0], [1, 1, 1, 1]]
    assert a.children.astype(int).tolist() == [
        [1, 0, 0, 0], [0, 1, 1, 0], [0, 0, 1, 1], [0, 1, 0, 0],
        [0, 0, 0, 0], [0, 0, 0, 1], [0, 0, 0, 0]]
    assert a.child_node.tolist() == [
        [1, -1, -1, -1], [-1, 2, 3, -1], [-1, -1, 5, 4], [-1, 5, -1, -1],
        [-1, -1, -1, -1], [-1, -1, -1, 6], [-1, -1, -1, -1]]
    assert a.is_final.tolist() == [False, False, False, False, True, False, True]
    assert "(shared; expanded above)" in tree.describe()


def test_node_of_mask_lookup():
    a = shipped("tunnel").to_arrays()
    assert a.node_of_mask[mask(0, 0, 0, 0)] == 0
    assert a.node_of_mask[mask(1, 0, 0, 0)] == 1
    assert a.node_of_mask[mask(1, 0, 1, 0)] == 3
    assert a.node_of_mask[mask(1, 1, 1, 1)] == 6
    assert a.node_of_mask[mask(0, 1, 0, 0)] == -1  # key1 without checkpoint: not a node
    assert a.node_of_mask[mask(1, 0, 1, 1)] == -1
    assert a.node_of_mask.dtype == np.int32
    for n in range(int(a.n_nodes)):
        assert a.node_of_mask[mask(*a.node_achieved[n])] == n
    assert (a.node_of_mask >= 0).sum() == int(a.n_nodes)


def test_padding():
    tree = shipped("e_maze")
    a = tree.to_arrays(max_nodes=8)
    assert a.node_achieved.shape == (8, 3) and a.children.shape == (8, 3)
    assert a.child_node.shape == (8, 3) and a.is_final.shape == (8,)
    assert a.node_valid.tolist() == [True] * 5 + [False] * 3
    assert int(a.n_nodes) == 5
    assert not a.node_achieved[5:].any() and not a.children[5:].any() and not a.is_final[5:].any()
    assert (a.child_node[5:] == -1).all()
    unpadded = tree.to_arrays()
    assert (a.node_achieved[:5] == unpadded.node_achieved).all()
    assert (a.node_of_mask == unpadded.node_of_mask).all()
    with pytest.raises(TreeError, match="max_nodes"):
        tree.to_arrays(max_nodes=4)


def test_plan_arrays():
    a = shipped("tunnel").plan_arrays()     # columns: checkpoint, key1, key2, goal
    assert a.task_plans.dtype == np.int32 and a.task_plans.tolist() == [
        [[0, 1, 3, -1], [0, 1, 2, 3], [0, 2, 1, 3]]]
    assert a.in_tree.tolist() == [True] * 4
    obj = point_maze_obj(["key", "remote", "door"])
    obj["tasks"].append({"instruction": "two plans", "plans": [["key", "door"], ["key", "remote", "door"]]})
    ms = MapSubgoals(("key", "remote", "door", "unused"), {"remote": ("key",), "door": ("key",)}, "door")
    a = parse_tree(obj, ms, "inline").plan_arrays()
    assert a.task_plans.tolist() == [[[0, 1, 2, -1], [-1, -1, -1, -1]], [[0, 2, -1, -1], [0, 1, 2, -1]]]
    assert a.in_tree.tolist() == [True, True, True, False]


def test_plans_need_no_node_table():
    """More than MAX_ARRAY_SUBGOALS predicates: the plans work; only the report node table refuses."""
    names = tuple(f"s{i}" for i in range(25))
    obj = {"format": FORMAT_VERSION, "map": "many", "subgoals": {},
           "tasks": [{"instruction": "all", "plans": [list(names)]}]}
    tree = parse_tree(obj, MapSubgoals(names, {}, "s24"), "inline")
    a = tree.plan_arrays()
    assert a.task_plans.tolist() == [[list(range(25))]] and a.in_tree.all()
    with pytest.raises(TreeError, match="node table.*at most 20.*Training does not need it"):
        tree.to_arrays()


def test_plans_may_use_predicate_names_directly():
    tree = parse_tree(point_maze_obj(["retrieve key (green ball)", "remote", "door"]),
                      MAPS["point_maze"], "inline")
    assert tree.plans == (("key", "remote", "door"),)


def test_same_plan_in_two_tasks_shares_nodes():
    obj = point_maze_obj()
    obj["tasks"].append({"instruction": "again", "plans": [["key", "remote", "door"]]})
    tree = parse_tree(obj, MAPS["point_maze"], "inline")
    assert tree.instructions == ("key, remote, door", "again")
    assert tree.n_nodes == 4 and len(tree.plans) == 1


def test_save_round_trip_and_overwrite(tmp_path):
    tree = shipped("tunnel")
    out = tmp_path / "tunnel.json"
    save_tree(tree, out)
    again = load_tree(out, MAPS["tunnel"], expected_map="tunnel")
    assert again.nodes == tree.nodes and again.edges == tree.edges
    assert again.to_dict() == tree.to_dict()
    assert json.loads(out.read_text()) == json.loads(builtin_tree_path("tunnel").read_text())
    with pytest.raises(FileExistsError, match="overwrite=True"):
        save_tree(tree, out)
    save_tree(point_maze_obj(), out, overwrite=True, map_subgoals=MAPS["point_maze"])
    assert load_tree(out, MAPS["point_maze"]).map_name == "point_maze"
    assert [p.name for p in tmp_path.iterdir()] == ["tunnel.json"]  # no temp files left


def test_save_validates_raw_dict(tmp_path):
    out = tmp_path / "bad.json"
    with pytest.raises(TreeError, match="bad.json.*unknown subgoal"):
        save_tree(point_maze_obj(["key", "remot", "door"]), out, map_subgoals=MAPS["point_maze"])
    assert not out.exists()


def test_builtin_tree_path_unknown_map():
    with pytest.raises(TreeError, match="no shipped tree for map 'mars'.*point_maze"):
        builtin_tree_path("mars")


def test_map_subgoals_validation():
    with pytest.raises(ValueError, match="final"):
        MapSubgoals(("a",), {}, "b")
    with pytest.raises(ValueError, match="unknown predicate"):
        MapSubgoals(("a",), {"a": ("z",)}, "a")
    ms = MapSubgoals(("a", "b"), {"b": ["a"]}, "b")
    assert ms.requires == {"a": (), "b": ("a",)}
    assert hash(ms) == hash(MapSubgoals(("a", "b"), {"b": ("a",)}, "b"))


# --------------------------------------------------------------------------- bad inputs


def _mutate(fn):
    obj = copy.deepcopy(point_maze_obj())
    fn(obj)
    return obj


def _set(path, value):
    def fn(obj):
        target = obj
        for key in path[:-1]:
            target = target[key]
        target[path[-1]] = value
    return fn


def _delete(key):
    return lambda obj: obj.pop(key)


def _plans(*plans):
    return _set(("tasks", 0, "plans"), [list(p) for p in plans])


BAD_OBJECTS = {
    "not_object": (lambda: [1, 2], "top level must be a JSON object"),
    "no_format": (lambda: _mutate(_delete("format")), 'missing "format"'),
    "bad_format": (lambda: _mutate(_set(("format",), "ldsc-tree/2")), "unsupported \"format\" 'ldsc-tree/2'"),
    "no_map": (lambda: _mutate(_delete("map")), 'missing key "map"'),
    "no_subgoals": (lambda: _mutate(_delete("subgoals")), 'missing key "subgoals"'),
    "no_tasks": (lambda: _mutate(_delete("tasks")), 'missing key "tasks"'),
    "unknown_top_key": (lambda: _mutate(_set(("task",), [])), "unknown key 'task' \\(did you mean 'tasks'"),
    "map_type": (lambda: _mutate(_set(("map",), 3)), '"map" must be a string, got int'),
    "subgoals_type": (lambda: _mutate(_set(("subgoals",), [])), '"subgoals" must be an object, got list'),
    "tasks_type": (lambda: _mutate(_set(("tasks",), {})), '"tasks" must be a list, got object'),
    "metadata_type": (lambda: _mutate(_set(("metadata",), "x")), '"metadata" must be an object or null'),
    "tasks_empty": (lambda: _mutate(_set(("tasks",), [])), '"tasks" is empty'),
    "task_type": (lambda: _mutate(_set(("tasks",), ["go"])), "task 0: must be an object"),
    "task_missing_plans": (lambda: _mutate(lambda o: o["tasks"][0].pop("plans")), 'task 0: missing key "plans"'),
    "task_missing_instruction": (lambda: _mutate(lambda o: o["tasks"][0].pop("instruction")),
                                 'task 0: missing key "instruction"'),
    "task_unknown_key": (lambda: _mutate(_set(("tasks", 0, "plan"), [])), "task 0: unknown key 'plan'"),
    "instruction_type": (lambda: _mutate(_set(("tasks", 0, "instruction"), None)),
                         '"instruction" must be a string, got null'),
    "plans_type": (lambda: _mutate(_set(("tasks", 0, "plans"), "key")), '"plans" must be a list of plans'),
    "plans_empty": (lambda: _mutate(_plans()), 'task 0: "plans" is empty'),
    "plan_type": (lambda: _mutate(_set(("tasks", 0, "plans"), ["key"])), "task 0, plan 0: a plan must be a list"),
    "plan_empty": (lambda: _mutate(_plans(["key", "remote", "door"], [])), "task 0, plan 1: plan is empty"),
    "step_type": (lambda: _mutate(_plans(["key", 2, "door"])), "plan 0, step 1: a subgoal must be a string"),
    "unknown_subgoal": (lambda: _mutate(_plans(["retrieve key (gren ball)", "remote", "door"])),
                        "task 0, plan 0, step 0: unknown subgoal 'retrieve key \\(gren ball\\)' "
                        "\\(did you mean 'retrieve key \\(green ball\\)'.*add it to \"subgoals\""),
    "phrase_to_unknown_predicate": (lambda: _mutate(_set(("subgoals", "go to the door"), "dor")),
                                    "'go to the door' maps to unknown predicate 'dor' \\(did you mean 'door'"),
    "phrase_value_type": (lambda: _mutate(_set(("subgoals", "go to the door"), 1)),
                          "must map to a predicate name string"),
    "phrase_shadows_predicate": (lambda: _mutate(_set(("subgoals", "key"), "door")),
                                 "'key' is itself a predicate name but maps to 'door'"),
    "not_ending_at_final": (lambda: _mutate(_plans(["key", "remote"])),
                            "plan ends at 'remote', not at the map's final subgoal 'door'"),
    "repeated_subgoal": (lambda: _mutate(_plans(["key", "retrieve key (green ball)", "remote", "door"])),
                         "step 1: subgoal 'key' is repeated"),
    "final_before_end": (lambda: _mutate(_plans(["key", "remote", "door", "key"])),
                         "step 2: final subgoal 'door' appears before the end"),
    "prerequisite_missing": (lambda: _mutate(_plans(["remote", "key", "door"])),
                             "step 0: 'remote' requires 'key', which this plan has not reached yet"),
    "duplicate_plan": (lambda: _mutate(_plans(["key", "remote", "door"],
                                              ["retrieve key (green ball)", "remote", "door"])),
                       "task 0, plan 1: duplicate of plan 0"),
}


@pytest.mark.parametrize("case", sorted(BAD_OBJECTS))
def test_bad_tree_file_raises(tmp_path, case):
    make, phrase = BAD_OBJECTS[case]
    path = tmp_path / f"{case}.json"
    path.write_text(json.dumps(make()))
    with pytest.raises(TreeError) as info:
        load_tree(path, MAPS["point_maze"], expected_map="point_maze")
    message = str(info.value)
    assert message.startswith(f"{path}: ")
    assert info.value.source == str(path)
    assert re.search(phrase, message), message


def test_bad_json_reports_line_and_column(tmp_path):
    path = tmp_path / "broken.json"
    path.write_text('{\n  "format": "ldsc-tree/1",\n  "map": "point_maze"\n  "tasks": []\n}\n')
    with pytest.raises(TreeError, match=r"broken\.json: invalid JSON at line 4, column 3"):
        load_tree(path, MAPS["point_maze"])


def test_wrong_map_for_environment(tmp_path):
    path = tmp_path / "wrong_map.json"
    path.write_text(builtin_tree_path("e_maze").read_text())
    with pytest.raises(TreeError, match=r"wrong_map\.json: \"map\" is 'e_maze' but the environment is 'tunnel'"):
        load_tree(path, MAPS["tunnel"], expected_map="tunnel")


def test_missing_file(tmp_path):
    path = tmp_path / "nope.json"
    with pytest.raises(TreeError, match=r"nope\.json: file not found"):
        load_tree(path, MAPS["u_maze"])
