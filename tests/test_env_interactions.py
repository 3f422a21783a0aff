"""Object interactions of Grid Kitchen: a table of preconditions -> action -> effects,
plus visibility of closed receptacles' contents and carrying nested objects."""
from __future__ import annotations

import dataclasses
from typing import Callable, Optional, Union

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import (Kitchen, PIXEL_CONFIG, STEP_PENALTY, SUCCESS_REWARD, all_poses,
                      first_of, interaction_action, slot_of)
from roma_jax.env import core
from roma_jax.env import objects as O
from roma_jax.env.objects import Interaction as I
from roma_jax.env.objects import ObjType as T
from roma_jax.env.types import HELD

Target = Union[str, Callable]


@dataclasses.dataclass(frozen=True)
class Case:
  id: str
  task: str
  pre: tuple           # ((Interaction, target), ...): preconditions, each must succeed
  inter: Optional[I]   # the tested interaction (None: `action` builds the flat action)
  target: Optional[Target]
  ok: bool
  check: Optional[Callable] = None   # check(before_state, after_state, kitchen)
  action: Optional[Callable] = None  # action(kitchen) -> flat action (for odd slots)
  teleport: Optional[Target] = None  # where to stand for `action` cases


def o_of(state):
  return jax.device_get(state.objects)


# ------------------------------------------------------------------------- effects
def picked(name):
  def check(before, after, k):
    i = k.idx(name)
    assert int(after.held) == i
    assert int(after.objects.parent[i]) == HELD
    assert int(before.objects.parent[i]) != HELD
    # Nothing else changed parent.
    others = np.arange(PIXEL_CONFIG.num_objects) != i
    np.testing.assert_array_equal(np.asarray(after.objects.parent)[others],
                                  np.asarray(before.objects.parent)[others])
  return check


def put_into(name, receptacle):
  def check(before, after, k):
    i, r = k.idx(name), k.idx(receptacle)
    assert int(before.held) == i
    assert int(after.held) == -1
    assert int(after.objects.parent[i]) == r
  return check


def field_is(name, field, value, before_value=None):
  def check(before, after, k):
    i = k.idx(name)
    if before_value is not None:
      assert getattr(before.objects, field)[i] == before_value, f"before: {field}"
    got = getattr(after.objects, field)[i]
    assert got == value, f"{field} of {name}: expected {value}, got {got}"
  return check


def all_of(*checks):
  def check(before, after, k):
    for c in checks:
      c(before, after, k)
  return check


def success_is(value):
  def check(before, after, k):
    assert bool(after.success) == value
  return check


def sliced(source, count):
  def check(before, after, k):
    src = k.idx(source)
    ob, oa = o_of(before), o_of(after)
    assert bool(ob.alive[src]) and not bool(oa.alive[src]), "the source must die"
    mine = np.asarray(oa.slice_of) == src
    assert mine.sum() == count
    assert not np.asarray(ob.alive)[mine].any(), "slices start dead"
    assert np.asarray(oa.alive)[mine].all(), "every slice appears"
    assert (np.asarray(oa.obj_type)[mine] == int(O.SLICEABLE[T(ob.obj_type[src])][0])).all()
    assert np.asarray(oa.sliced)[mine].all()
    # The slices appear where the source was, on the same receptacle.
    np.testing.assert_array_equal(np.asarray(oa.parent)[mine], ob.parent[src])
    pos_b = np.asarray(core.world_positions(PIXEL_CONFIG, before.objects,
                                            before.agent_cell, before.yaw)[0])
    pos_a = np.asarray(core.world_positions(PIXEL_CONFIG, after.objects,
                                            after.agent_cell, after.yaw)[0])
    d = np.linalg.norm(pos_a[mine] - pos_b[src], axis=1)
    assert (d < 0.1).all(), d
    # Other objects did not die or appear.
    other = ~mine & (np.arange(mine.size) != src)
    np.testing.assert_array_equal(np.asarray(oa.alive)[other], np.asarray(ob.alive)[other])
  return check


def cooked(target):
  def check(before, after, k):
    i = k.idx(target)
    assert not bool(before.objects.cooked[i])
    assert bool(after.objects.cooked[i])
    assert int(after.objects.temperature[i]) == O.HOT
  return check


def not_cooked(target):
  def check(before, after, k):
    assert not bool(after.objects.cooked[k.idx(target)])
  return check


SLICE_IN_TOASTER = first_of(T.BreadSliced)       # resolved on the current state
FREE_SLICE = first_of(T.BreadSliced, not_in="Toaster")
N_BREAD_SLICES = O.SLICEABLE[T.Bread][1]

CASES = [
    # ---- pickup
    Case("pickup_empty_hand", "make_coffee", (), I.Pickup, "Mug", True, picked("Mug")),
    Case("pickup_full_hand", "make_coffee", ((I.Pickup, "Mug"),), I.Pickup, "Cup", False),
    Case("pickup_fixture", "make_coffee", (), I.Pickup, "Fridge", False),
    # ---- put / open / close
    Case("put_empty_hand", "make_coffee", (), I.Put, "DiningTable", False),
    Case("put_closed_fridge", "make_coffee", ((I.Pickup, "Mug"),), I.Put, "Fridge", False),
    Case("put_open_fridge", "make_coffee", ((I.Pickup, "Mug"), (I.Open, "Fridge")), I.Put,
         "Fridge", True, put_into("Mug", "Fridge")),
    Case("put_on_table", "make_coffee", ((I.Pickup, "Mug"),), I.Put, "DiningTable", True,
         put_into("Mug", "DiningTable")),
    Case("put_not_accepted", "toast_bread", ((I.Pickup, "Tomato"),), I.Put, "Toaster", False),
    Case("put_into_full_toaster", "toast_bread",
         ((I.Pickup, SLICE_IN_TOASTER), (I.Put, "Toaster"), (I.Pickup, FREE_SLICE)),
         I.Put, "Toaster", False),
    Case("put_non_receptacle", "make_coffee", ((I.Pickup, "Mug"),), I.Put, "Egg", False),
    Case("open_fridge", "make_coffee", (), I.Open, "Fridge", True,
         field_is("Fridge", "is_open", True, before_value=False)),
    Case("open_open_fridge", "make_coffee", ((I.Open, "Fridge"),), I.Open, "Fridge", False),
    Case("close_fridge", "make_coffee", ((I.Open, "Fridge"),), I.Close, "Fridge", True,
         field_is("Fridge", "is_open", False, before_value=True)),
    Case("close_closed_fridge", "make_coffee", (), I.Close, "Fridge", False),
    Case("open_non_openable", "make_coffee", (), I.Open, "CoffeeMachine", False),
    # ---- slice
    Case("slice_without_knife", "slice_bread", (), I.Slice, "Bread", False),
    Case("slice_holding_plate", "slice_bread", ((I.Pickup, "Plate"),), I.Slice, "Bread",
         False),
    Case("slice_non_sliceable", "slice_bread", ((I.Pickup, "Knife"),), I.Slice, "Cup", False),
    Case("slice_with_knife", "slice_bread", ((I.Pickup, "Knife"),), I.Slice, "Bread", True,
         all_of(sliced("Bread", N_BREAD_SLICES), success_is(True))),
    Case("slice_apple", "slice_lettuce_apple_potato", ((I.Pickup, "Knife"),), I.Slice,
         "Apple", True, sliced("Apple", O.SLICEABLE[T.Apple][1])),
    # ---- toaster
    Case("toaster_off_no_toast", "toast_bread", ((I.Pickup, SLICE_IN_TOASTER),), I.Put,
         "Toaster", True,
         all_of(put_into(SLICE_IN_TOASTER, "Toaster"), not_cooked(SLICE_IN_TOASTER),
                success_is(False))),
    Case("toaster_on_toasts", "toast_bread", ((I.Pickup, SLICE_IN_TOASTER), (I.Put, "Toaster")),
         I.ToggleOn, "Toaster", True,
         all_of(field_is("Toaster", "is_on", True), cooked(SLICE_IN_TOASTER),
                success_is(True))),
    Case("toaster_on_twice", "toast_bread", ((I.ToggleOn, "Toaster"),), I.ToggleOn,
         "Toaster", False),
    Case("toaster_off", "toast_bread", ((I.ToggleOn, "Toaster"),), I.ToggleOff, "Toaster",
         True, field_is("Toaster", "is_on", False, before_value=True)),
    Case("toaster_off_when_off", "toast_bread", (), I.ToggleOff, "Toaster", False),
    Case("toggle_non_toggleable", "toast_bread", (), I.ToggleOn, "Egg", False),
    # ---- sink
    Case("fill_outside_sink", "fill_cup", (), I.Fill, "Cup", False),
    Case("fill_in_basin", "fill_cup", ((I.Pickup, "Cup"), (I.Put, "SinkBasin")), I.Fill,
         "Cup", True,
         all_of(field_is("Cup", "liquid", O.LIQUID_WATER, before_value=O.LIQUID_NONE),
                success_is(True))),
    Case("fill_full_cup", "fill_cup",
         ((I.Pickup, "Cup"), (I.Put, "SinkBasin"), (I.Fill, "Cup")), I.Fill, "Cup", False),
    Case("faucet_cleans_bowl", "clean_bowl", ((I.Pickup, "Bowl"), (I.Put, "SinkBasin")),
         I.ToggleOn, "Faucet", True,
         all_of(field_is("Bowl", "dirty", False, before_value=True),
                field_is("Faucet", "is_on", True), success_is(True))),
    Case("second_faucet_cleans_bowl", "clean_bowl", ((I.Pickup, "Bowl"), (I.Put, "SinkBasin")),
         I.ToggleOn, "Faucet1", True,
         all_of(field_is("Bowl", "dirty", False, before_value=True), success_is(True))),
    Case("faucet_bowl_elsewhere", "clean_bowl", (), I.ToggleOn, "Faucet", True,
         all_of(field_is("Bowl", "dirty", True), success_is(False))),
    # ---- stove
    Case("knob_cooks_potato_in_pot", "cook_potato", ((I.Pickup, "Potato"), (I.Put, "Pot")),
         I.ToggleOn, "StoveKnob0", True,
         all_of(cooked("Potato"), field_is("StoveKnob0", "is_on", True), success_is(True))),
    Case("other_knob_does_not_cook", "cook_potato", ((I.Pickup, "Potato"), (I.Put, "Pot")),
         I.ToggleOn, "StoveKnob1", True, all_of(not_cooked("Potato"), success_is(False))),
    # The microwave cooks, but D.2's task is "Cook Potato on Stove" (issue 66).
    Case("microwave_cooks_when_closed", "cook_potato",
         ((I.Pickup, "Potato"), (I.Open, "Microwave"), (I.Put, "Microwave"),
          (I.Close, "Microwave")), I.ToggleOn, "Microwave", True,
         all_of(cooked("Potato"), success_is(False))),
    Case("pan_on_lit_burner_cooks_not_success", "cook_potato",
         ((I.Pickup, "Potato"), (I.Put, "Pan")), I.ToggleOn, "StoveKnob3", True,
         all_of(cooked("Potato"), success_is(False))),
    Case("sliced_potato_in_pot_on_stove", "cook_potato",
         ((I.Pickup, "Knife"), (I.Slice, "Potato"), (I.Put, "DiningTable"),
          (I.Pickup, first_of(T.PotatoSliced)), (I.Put, "Pot")), I.ToggleOn, "StoveKnob0",
         True, all_of(cooked(first_of(T.PotatoSliced)), success_is(True))),
    Case("microwave_open_does_not_cook", "cook_potato",
         ((I.Pickup, "Potato"), (I.Open, "Microwave"), (I.Put, "Microwave")), I.ToggleOn,
         "Microwave", True, all_of(not_cooked("Potato"), success_is(False))),
    Case("burner_is_not_toggleable", "cook_potato", (), I.ToggleOn, "StoveBurner0", False),
    # ---- coffee
    Case("coffee_machine_makes_coffee", "make_coffee",
         ((I.Pickup, "Mug"), (I.Put, "CoffeeMachine")), I.ToggleOn, "CoffeeMachine", True,
         all_of(field_is("Mug", "liquid", O.LIQUID_COFFEE, before_value=O.LIQUID_NONE),
                success_is(True))),
    Case("coffee_machine_empty", "make_coffee", (), I.ToggleOn, "CoffeeMachine", True,
         all_of(field_is("Mug", "liquid", O.LIQUID_NONE), success_is(False))),
    # ---- odd slots
    Case("empty_slot", "make_coffee", (), None, None, False,
         action=lambda k: interaction_action(empty_slot(k), I.Pickup),
         teleport="DiningTable"),
    Case("out_of_reach", "make_coffee", (), None, None, False,
         action=lambda k: interaction_action(far_pickupable_slot(k), I.Pickup),
         teleport="DiningTable"),
]


def empty_slot(k: Kitchen) -> int:
  mask = np.asarray(k.state.visible_mask)
  assert not mask.all(), "the setup needs a padded slot"
  return int(np.argmin(mask))


def far_pickupable_slot(k: Kitchen) -> int:
  s = k.state
  far = (np.asarray(s.visible_mask)
         & (np.asarray(s.visible_dist) > PIXEL_CONFIG.interact_distance)
         & O.PICKUPABLE_MASK[np.asarray(s.objects.obj_type)[np.maximum(
             np.asarray(s.visible_idx), 0)]])
  assert far.any(), "the setup needs a visible pickupable object out of reach"
  return int(np.argmax(far))


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_interaction(case: Case):
  k = Kitchen(case.task)
  for inter, target in case.pre:
    k.interact(inter, target, expect_ok=True)
  if case.action is None:
    k.teleport(case.target)
    action = interaction_action(slot_of(k.state, k.idx(case.target)), case.inter)
  else:
    k.teleport(case.teleport)
    action = case.action(k)
  before = k.state
  ts = k.act(action)
  after = k.state
  assert bool(ts.action_ok) == case.ok
  chex.assert_type(ts.action_ok, bool)
  # Every step counts and costs, succeeded or not.
  assert int(after.step_count) == int(before.step_count) + 1
  expected_reward = SUCCESS_REWARD if bool(ts.success) else STEP_PENALTY
  assert np.float32(ts.reward) == expected_reward
  assert bool(ts.terminated) == bool(ts.success)
  # The agent does not move when interacting.
  np.testing.assert_array_equal(after.agent_cell, before.agent_cell)
  assert (int(after.yaw), int(after.pitch)) == (int(before.yaw), int(before.pitch))
  if not case.ok:
    # A failed interaction changes nothing in the world.
    chex.assert_trees_all_equal(after.objects, before.objects)
    assert int(after.held) == int(before.held)
    assert bool(after.success) == bool(before.success)
  else:
    assert case.check is not None
    case.check(before, after, k)


def test_out_of_reach_object_is_reachable_when_close():
  """Control for `out_of_reach`: the same object can be picked up from nearby."""
  k = Kitchen("make_coffee").teleport("DiningTable")
  slot = far_pickupable_slot(k)
  far = int(k.state.visible_idx[slot])
  assert float(k.state.visible_dist[slot]) > PIXEL_CONFIG.interact_distance
  k.interact(I.Pickup, far, expect_ok=True)
  assert int(k.state.held) == far


def test_failed_interaction_costs_a_step():
  k = Kitchen("slice_bread")
  k.teleport("Bread")
  slot = slot_of(k.state, k.idx("Bread"))
  rewards, counts = [], []
  for _ in range(3):   # slicing without a knife, repeatedly
    ts = k.act(interaction_action(slot, I.Slice))
    assert not bool(ts.action_ok)
    rewards.append(float(ts.reward))
    counts.append(int(k.state.step_count))
  np.testing.assert_allclose(rewards, [float(STEP_PENALTY)] * 3)
  assert counts == [1, 2, 3]
  assert not bool(ts.truncated) and not bool(ts.terminated)


# ------------------------------------------------------------ hidden fridge contents
@jax.jit
def _visible_from_all_poses(objects, params):
  cells, yaws, pitches = (jnp.asarray(x) for x in all_poses())

  def one(cell, yaw, pitch):
    vis = core.visibility(PIXEL_CONFIG, params, objects, cell, yaw, pitch)
    idx, mask, _ = core._select_visible(PIXEL_CONFIG, vis)
    return jnp.zeros(objects.alive.shape, bool).at[jnp.where(mask, idx, objects.alive.size)
                                                   ].set(True, mode="drop")

  return jnp.any(jax.vmap(one)(cells, yaws, pitches), axis=0)


def test_closed_fridge_hides_its_contents():
  k = Kitchen("make_coffee")
  mug, fridge = k.idx("Mug"), k.idx("Fridge")
  k.interact(I.Pickup, "Mug", expect_ok=True)
  k.interact(I.Open, "Fridge", expect_ok=True)
  k.interact(I.Put, "Fridge", expect_ok=True)
  assert int(k.state.objects.parent[mug]) == fridge
  # Open: the mug inside is visible (and interactable) from the fridge pose.
  k.teleport("Mug")
  assert mug in np.asarray(k.state.visible_idx)
  k.interact(I.Close, "Fridge", expect_ok=True)
  # Closed: invisible from the current pose, no interactable pose exists, and it is
  # in no observation slot from any pose of the kitchen, while the fridge still is.
  assert mug not in np.asarray(k.state.visible_idx)
  assert fridge in np.asarray(k.state.visible_idx)
  k.teleport("Mug", expect_found=False)
  seen = np.asarray(_visible_from_all_poses(k.state.objects, k.params))
  assert not seen[mug]
  assert seen[fridge]
  # Re-opened: visible again.
  k.interact(I.Open, "Fridge", expect_ok=True)
  assert mug in np.asarray(k.state.visible_idx)
  assert np.asarray(_visible_from_all_poses(k.state.objects, k.params))[mug]
  k.teleport("Mug")
  k.interact(I.Pickup, "Mug", expect_ok=True)
  # Context rule: being in the fridge made it cold.
  assert int(k.state.objects.temperature[mug]) == O.COLD


def test_carrying_a_plate_carries_its_contents():
  k = Kitchen("apple_on_plate_table")
  apple, plate = k.idx("Apple"), k.idx("Plate")
  k.interact(I.Pickup, "Apple", expect_ok=True)
  k.interact(I.Put, "Plate", expect_ok=True)
  assert int(k.state.objects.parent[apple]) == plate
  k.interact(I.Pickup, "Plate", expect_ok=True)
  assert int(k.state.held) == plate
  assert int(k.state.objects.parent[apple]) == plate   # still on the plate

  def positions():
    pos, held_chain, hidden = core.world_positions(
        PIXEL_CONFIG, k.state.objects, k.state.agent_cell, k.state.yaw)
    return np.asarray(pos), np.asarray(held_chain), np.asarray(hidden)

  pos0, chain, hidden = positions()
  assert chain[apple] and chain[plate] and not hidden[apple]
  rel0 = pos0[apple] - pos0[plate]
  assert np.linalg.norm(rel0[:2]) < 0.3 and rel0[2] > 0   # resting on it
  # Walk around: the apple follows the plate, at the same relative position.
  moved = 0
  for nav in (O.Nav.MoveBack, O.Nav.RotateRight, O.Nav.MoveAhead, O.Nav.MoveAhead,
              O.Nav.RotateLeft, O.Nav.MoveLeft):
    ts = k.act(int(nav))
    moved += bool(ts.action_ok)
    pos, chain, _ = positions()
    np.testing.assert_allclose(pos[apple] - pos[plate], rel0, atol=1e-5)
    assert chain[apple]
    # Both are shown while carried.
    assert apple in np.asarray(k.state.visible_idx)
    assert plate in np.asarray(k.state.visible_idx)
  assert moved >= 3
  assert np.linalg.norm(pos[plate] - pos0[plate]) > PIXEL_CONFIG.cell_size   # it went along
  assert np.linalg.norm(pos[apple] - pos0[apple]) > PIXEL_CONFIG.cell_size
  # Putting the plate on the table completes the task with the apple still on it.
  ts = k.interact(I.Put, "DiningTable", expect_ok=True)
  assert bool(ts.success) and bool(ts.terminated)
  assert int(k.state.objects.parent[plate]) == k.idx("DiningTable")
  assert int(k.state.objects.parent[apple]) == plate


def test_contents_sit_at_their_receptacle_plus_their_own_offset():
  """Issue 66: an object in a receptacle is at the receptacle's position + its OWN offset
  + the receptacle type's inner height, so contents spread and a plate's offset is not
  applied again to what is on it: on a counter, and on a plate in the fridge."""
  k = Kitchen("apple_on_plate_table")
  apple, plate, counter, fridge = (k.idx(n) for n in ("Apple", "Plate", "CounterTop0",
                                                      "Fridge"))
  o = o_of(k.state)
  assert int(o.parent[plate]) == counter
  off = np.concatenate([np.asarray(o.offset), np.zeros((o.offset.shape[0], 1))], 1)
  assert not np.allclose(off[apple], off[plate]) and np.abs(off[plate]).max() > 0
  dz = lambda i: np.array([0.0, 0.0, O.INNER_DZ[int(o.obj_type[i])]])

  def pos():
    return np.asarray(core.world_positions(PIXEL_CONFIG, k.state.objects, k.state.agent_cell,
                                           k.state.yaw)[0])

  p = pos()
  np.testing.assert_allclose(p[plate], p[counter] + off[plate] + dz(counter), atol=1e-6)
  k.interact(I.Pickup, "Apple", expect_ok=True)
  k.interact(I.Put, "Plate", expect_ok=True)
  p = pos()
  np.testing.assert_allclose(p[apple], p[plate] + off[apple] + dz(plate), atol=1e-6)
  k.interact(I.Pickup, "Plate", expect_ok=True)
  k.interact(I.Open, "Fridge", expect_ok=True)
  k.interact(I.Put, "Fridge", expect_ok=True)
  assert int(k.state.objects.parent[plate]) == fridge
  p = pos()
  np.testing.assert_allclose(p[plate], p[fridge] + off[plate] + dz(fridge), atol=1e-6)
  np.testing.assert_allclose(p[apple], p[fridge] + off[plate] + dz(fridge) + off[apple]
                             + dz(plate), atol=1e-6)
