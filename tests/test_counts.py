"""Published counts across restarts and the summary's word on them (no processes)."""

from __future__ import annotations

from grid.cli.run import describe_losses
from grid.launch.losses import EXIT_STATUS
from grid.launch.summary import published_counts

S = "ates/r/aquifer/state"
F = "ates/r/aquifer/forecast"


def test_a_chain_counts_each_incarnation_once_and_the_checkpoint_beats_stale_statistics():
    # killed at period 25: its statistics are a second old (23 states), its checkpoint of period 24
    # holds 25; the restarted one took those over and published 35 more
    dead = {"published": {S: 23, F: 22}}
    restarted = {"published": {S: 60, F: 59}, "published_inherited": {S: 25, F: 24}}
    assert published_counts([[dead, restarted]]) == {S: 60, F: 59}
    # statistics lost altogether (killed before it wrote them)
    assert published_counts([[{}, restarted]]) == {S: 60, F: 59}
    # sent after its checkpoint, before it died: counted (the log holds it too)
    assert published_counts([[{"published": {S: 26}}, restarted]]) == {S: 61, F: 59}
    # a restart without a checkpoint takes nothing over: the incarnations add up
    assert published_counts([[{"published": {S: 25}}, {"published": {S: 35}}]]) == {S: 60}
    # separate processes are chains of their own
    assert published_counts([[{"published": {S: 2}}], [{"published": {S: 3}}]]) == {S: 5}


def test_the_last_line_names_the_key_and_both_numbers_whichever_side_is_larger():
    losses = {
        "messages_lost": {
            "count": 2,
            "by_key": {"ates/r/aquifer/state": 2},
            "published_recorded": {"ates/r/aquifer/state": [60, 58]},
        },
        "messages_unaccounted": {
            "count": 1,
            "by_key": {"ates/r/notice/b01": 1},
            "published_recorded": {"ates/r/notice/b01": [3, 4]},
        },
    }
    text = describe_losses(losses)
    assert "2 messages published but not recorded on 1 keys (aquifer/state published 60, recorded 58)" in text
    assert "1 messages recorded but not published on 1 keys (notice/b01 published 3, recorded 4)" in text
    assert describe_losses({}) == ""
    assert EXIT_STATUS["messages_unaccounted"] not in (0, EXIT_STATUS["messages_lost"])
