"""Sliding windows (N_w, N_s, clamped last window, short videos) and the window that reports each frame."""

import pytest

from vmr.adapt.windows import fade_weights, reporting_windows, sliding_windows


def _spans(windows):
    return [(w.start, w.stop) for w in windows]


def test_paper_sizes_on_a_video_that_the_stride_divides():
    assert _spans(sliding_windows(100, 50, 10)) == [(0, 50), (10, 60), (20, 70), (30, 80), (40, 90), (50, 100)]


def test_last_window_is_clamped_to_the_end():
    assert _spans(sliding_windows(57, 50, 10)) == [(0, 50), (7, 57)]
    assert _spans(sliding_windows(6, 4, 2)) == [(0, 4), (2, 6)]
    assert _spans(sliding_windows(7, 4, 2)) == [(0, 4), (2, 6), (3, 7)]


@pytest.mark.parametrize("n", [1, 2, 30, 50])
def test_a_video_no_longer_than_a_window_is_one_window(n):
    assert _spans(sliding_windows(n, 50, 10)) == [(0, n)]


@pytest.mark.parametrize("n,size,stride", [(100, 50, 10), (57, 50, 10), (13, 4, 3), (9, 3, 3), (370, 50, 10)])
def test_windows_cover_the_video_with_full_length_windows(n, size, stride):
    windows = sliding_windows(n, size, stride)
    assert [w.index for w in windows] == list(range(len(windows)))
    assert all(len(w) == min(size, n) for w in windows)
    assert windows[0].start == 0 and windows[-1].stop == n
    starts = [w.start for w in windows]
    assert starts == sorted(set(starts))  # increasing, no repeated window
    covered = {p for w in windows for p in w.positions}
    assert covered == set(range(n))


@pytest.mark.parametrize("n,size,stride", [(100, 50, 10), (57, 50, 10), (7, 4, 2), (9, 3, 2)])
def test_each_frame_is_reported_by_the_last_window_containing_it(n, size, stride):
    windows = sliding_windows(n, size, stride)
    report = reporting_windows(windows, n)
    for p, w in enumerate(report):
        assert p in windows[w].positions
        assert all(p not in later.positions for later in windows[w + 1:])


def test_reporting_examples():
    assert reporting_windows(sliding_windows(7, 4, 2), 7) == [0, 0, 1, 2, 2, 2, 2]
    assert reporting_windows(sliding_windows(100, 50, 10), 100)[:12] == [0] * 10 + [1, 1]


def test_middle_frame():
    w = sliding_windows(100, 50, 10)[1]
    assert w.middle == 10 + 24
    assert sliding_windows(5, 50, 10)[0].middle == 2


@pytest.mark.parametrize("args,name", [((0, 50, 10), "num_frames"), ((10, 0, 10), "size"), ((10, 5, -1), "stride"),
                                       ((10.0, 5, 1), "num_frames"), ((10, True, 1), "size"),
                                       ((10, 3, 5), "skip frames")])
def test_bad_arguments_name_the_argument(args, name):
    with pytest.raises(ValueError, match=name):
        sliding_windows(*args)


def test_windows_that_do_not_cover_the_video_are_refused():
    with pytest.raises(ValueError, match="lie in no window"):
        reporting_windows(sliding_windows(4, 4, 1), 6)


def test_fade_weights_cross_fade_each_reported_stretch_from_the_previous_window():
    windows = sliding_windows(70, 20, 10)  # the demo's: [0, 20), [10, 30), ..., [50, 70)
    fade = fade_weights(windows, 70)
    total = [sum(f.get(p, 0.0) for f in fade) for p in range(70)]
    assert all(abs(x - 1.0) < 1e-12 for x in total) and all(v > 0 for f in fade for v in f.values())
    assert fade[0] == {**{p: 1.0 for p in range(10)}, **{p: 1 - (p - 9) / 11 for p in range(10, 20)}}
    own = [fade[1][p] for p in range(10, 20)]
    assert all(x < y for x, y in zip(own, own[1:])) and own[0] < 0.1 and own[-1] > 0.9
    # the clamped last window reports 50..69; window 4 [40, 60) shares 50..59, so 60..69 are its alone
    assert [fade[5][p] for p in range(60, 70)] == [1.0] * 10 and set(fade[4]) == set(range(40, 60))
    assert fade_weights(sliding_windows(5, 8, 2), 5) == [{p: 1.0 for p in range(5)}]  # one window
    # every frame is mixed from at most two consecutive windows, the later being its reporting window
    reporting = reporting_windows(windows, 70)
    for p in range(70):
        ks = [k for k, f in enumerate(fade) if p in f]
        assert ks[-1] == reporting[p] and len(ks) <= 2 and (len(ks) == 1 or ks[0] == ks[1] - 1)
