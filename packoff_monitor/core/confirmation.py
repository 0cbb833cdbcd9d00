"""The alarm state machine: run counting, raise, revision of type and segment, clear, restore.

One step function, :meth:`Confirmation.step`, run by the detector's streaming
path on every sample and by its batch path on every sample where something
can happen (:attr:`Confirmation.at_rest` says when a sample can be skipped:
no alarm, no run, no restore pending, and the sample neither above threshold
nor outside a hold - then the step would change nothing and say ``ok``).

Confirmation and clearing: ``confirm_samples`` consecutive samples above
threshold outside a hold raise the alarm (the paper's 100 samples = 10 s),
or half as many once the run's samples, each counted 1 + its strength (the
detector's ``strong_factor``: ln(g / (k h)) beyond k h), sum to
``confirm_samples`` and half a confirmation of votes name one type (and one
segment, for a pack-off);
``clear_samples`` samples with both g below ``clear_fraction`` h clear it
(hysteresis, not in the paper; samples between that level and h pause the
count, samples above h restart it). The incident raised is the majority of
the *plausible* isolations over the run (samples where no incident is
plausible do not vote; if none voted, the current sample's best score is
taken). With ``explained`` (the detector's ``raise_explained``, not in the
paper) the alarm is raised only once half a confirmation of the run's
samples was plausibly isolated as one type, as a change on top of a standing
alarm is; a run above threshold that fits no incident stays a warning
without a type. While the alarm is active and the run continues, the type is revised
to the run's majority once that has more than 2 × ``confirm_samples`` votes,
and a pack-off's segment to the majority segment, with a ``reclassified``
event; the ``raised`` event keeps the type at confirmation. Before
confirmation the warning names the
majority of the run's plausible isolations, or no type at all while none is
plausible yet (the onset of a change fits no incident's pattern reliably).

Changes on top of a standing alarm (not in the paper). Once the detector has
*anchored* the alarm (taken its shift as the reference for further changes,
``anchor_after_s`` after the raise), each step receives the sample's on-top
test (:class:`OnTop`): above threshold against the anchor, and the isolation
of the shift since the anchor. ``confirm_samples`` of them in a row outside a
hold confirm a further change: another incident or another segment is
``raised`` as the alarm's new call (the operator is told, as from a quiet
state); the same call growing, or the shift going back towards μ0 (the cause
easing), only moves the anchor; a change that fits no incident yet is watched
on until it does (half a confirmation of plausible votes). The revision above
stops once anchored: a later change is an on-top change, not a re-vote of the
whole run.
"""

from collections import deque
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class Alarm:
    """An alarm raised (or restored): incident, 1-based segment (pack-off only), onset, s."""

    incident: str
    segment: object
    onset_s: object


@dataclass(frozen=True, slots=True)
class Verdict:
    """What the state machine says at one sample.

    Attributes
    ----------
    level : str
        ``'ok'``, ``'warn'`` (change detected, not confirmed) or ``'error'`` (confirmed).
    incident : str
        ``'none'`` or one of :data:`~packoff_monitor.core.detector_config.INCIDENTS`.
    segment : int or None
        1-based segment of a pack-off.
    onset_s : float or None
        First sample of the run behind the verdict, s.
    event : str or None
        ``'raised'``, ``'reclassified'``, ``'peak'``, ``'cleared'`` or
        ``'rereferenced'`` (the detector's, :attr:`DetectorConfig.bias_after_s`)
        on the sample where that happens.
    restored : bool
        A warning for an alarm restored from the event log, not yet re-checked.
    anchor : str or None
        The detector moves the anchor of the standing alarm to this sample:
        ``'all'`` of it, or only the components going back towards μ0
        (``'easing'``: what else has moved since the anchor stays to be seen).
    """

    level: str
    incident: str
    segment: object = None
    onset_s: object = None
    event: object = None
    restored: bool = False
    anchor: object = None


@dataclass(frozen=True, slots=True)
class OnTop:
    """The on-top test of one sample of an anchored alarm (see the module docstring)."""

    above: bool           # g against the anchor above its threshold
    incident: str         # isolation of the shift since the anchor
    plausible: bool
    segment: object       # its localization (pack-off)
    easing: bool          # the shift since the anchor only goes back towards μ0
    size: float = 0.0     # norm of the further change, window-mean σ


#: The verdict of a sample where nothing happens.
AT_REST = Verdict('ok', 'none')


def _majority(counts: dict):
    return max(counts, key=counts.get)


class Confirmation:
    """The alarm state machine (see the module docstring).

    Parameters
    ----------
    confirm_samples, clear_samples : int
        :class:`DetectorConfig` ``confirm_samples`` and ``clear_samples``.
    """

    __slots__ = ('confirm', 'clear', 'explained', 'run', 'onset_s', 'counts', 'seg_counts',
                 'active', 'quiet', 'restore_pending', 'anchored', 'top_run', 'top_onset_s',
                 'top_counts', 'top_seg_counts', 'settle_s', 'eased_s', 'top_sizes',
                 'evidence')

    def __init__(self, confirm_samples: int, clear_samples: int, explained: bool = False,
                 settle_s: float = 0.0):
        self.confirm = int(confirm_samples)
        self.evidence = 0.0           # the run's samples, each 1 + its strength
        self.settle_s = float(settle_s)
        self.clear = int(clear_samples)
        self.explained = bool(explained)
        self.run = 0                  # consecutive samples above outside a hold
        self.onset_s = None           # first sample of the run
        self.counts = {}              # incident -> plausible isolations in the run
        self.seg_counts = {}          # segment -> plausible pack-off localizations
        self.active = None            # Alarm or None
        self.quiet = 0                # samples below the clearing level
        self.restore_pending = None   # Alarm restored from the event log, not re-checked
        self.anchored = False         # the detector holds an anchor for the active alarm
        self.top_run = 0              # consecutive on-top samples above outside a hold
        self.top_onset_s = None
        self.top_counts = {}
        self.top_seg_counts = {}
        self.eased_s = None           # last on-top sample where the standing shift eased
        self.top_sizes = deque(maxlen=self.confirm + 1)   # OnTop.size over the on-top run

    @property
    def at_rest(self) -> bool:
        """Tell whether a sample not above threshold outside a hold can be skipped."""
        return self.active is None and self.run == 0 and self.restore_pending is None

    def restore(self, alarm: Alarm) -> None:
        """Resume ``alarm``, active when a previous detector process stopped.

        Until the first sample with a full window outside a hold the verdict
        is ``warn`` for it (``restored``); on that sample the alarm is
        re-raised at once if g is above h (no further confirmation: it was
        confirmed before the restart), or cleared if not. Either way an event
        is emitted, so that the durable log stays consistent.
        """
        self.restore_pending = alarm

    def relocate(self, deepest) -> None:
        """Sensors in use changed: drop the location votes, move the alarm to its group.

        ``deepest`` maps a segment to the deepest of its merged group
        (:attr:`packoff_monitor.core.segments.SegmentTopology.deepest`).
        """
        self.seg_counts = {}
        act = self.active
        if act is not None and act.segment is not None:
            self.active = Alarm(act.incident, int(deepest[act.segment]), act.onset_s)

    def step(self, t_s: float, above: bool, low: bool, holding: bool, changing: bool,
             hold_end: bool, full: bool, incident: str, plausible: bool,
             segment, top: OnTop = None, strength: float = 0.0) -> Verdict:
        """Advance by one sample.

        Parameters
        ----------
        t_s : float
            Time of the sample, s.
        above, low : bool
            g above its threshold / both g below the clearing level.
        holding, changing, hold_end : bool
            :class:`packoff_monitor.core.holds.Holds` of the sample.
        full : bool
            The GLRT window of Θ_D is full.
        incident, plausible : str, bool
            The sample's isolation (meaningful when above outside a hold).
        segment : int or None
            The sample's localization (meaningful for a pack-off).
        top : OnTop or None
            The on-top test, for an anchored alarm with a full window.
        strength : float
            What the sample counts towards confirmation beyond 1
            (:attr:`~packoff_monitor.core.detector.Features.strength`; 0: a sample).
        """
        if changing:
            self.run = 0            # a run that began with the move does not count
            self.top_run = 0
            # The votes belong to the run (a new run starts them afresh); dropped with
            # it, so that a sample skipped at rest (Detector.run) leaves what a step would.
            self.counts, self.seg_counts = {}, {}
        if hold_end:
            self.run = 0
            self.top_run = 0
            self.counts, self.seg_counts = {}, {}
        res = self.restore_pending
        if res is not None and self.active is None:
            if not full or holding:
                return Verdict('warn', res.incident, res.segment, res.onset_s, restored=True)
            self.restore_pending = None
            if above:
                self.active = res
                self.quiet = 0
                self.run = self.confirm
                return Verdict('error', res.incident, res.segment, res.onset_s, 'raised')
            return Verdict('ok', res.incident, res.segment, res.onset_s, 'cleared')
        now_inc, now_seg = 'none', None
        if above and not holding:
            if self.run == 0:
                self.onset_s = t_s
                self.counts, self.seg_counts = {}, {}
                self.evidence = 0.0
            self.run += 1
            self.evidence += 1.0 + strength
            now_inc = incident
            if plausible:
                self.counts[incident] = self.counts.get(incident, 0) + 1
            if incident == 'pack_off':
                now_seg = segment
                if plausible:
                    self.seg_counts[segment] = self.seg_counts.get(segment, 0) + 1
        elif not above:
            self.run = 0
            self.counts, self.seg_counts = {}, {}
        act = self.active
        if act is None:
            if self._confirmed() and (not self.explained or self._fits()):
                inc = _majority(self.counts) if self.counts else now_inc
                seg = None
                if inc == 'pack_off':
                    seg = _majority(self.seg_counts) if self.seg_counts else now_seg
                self.active = Alarm(inc, seg, self.onset_s)
                self.quiet = 0
                return Verdict('error', inc, seg, self.onset_s, 'raised')
            if self.run > 0:
                if not self.counts:
                    return Verdict('warn', 'none', None, self.onset_s)
                inc = _majority(self.counts)
                seg = None
                if inc == 'pack_off':
                    seg = _majority(self.seg_counts) if self.seg_counts else now_seg
                return Verdict('warn', inc, seg, self.onset_s)
            return AT_REST
        move_anchor = None
        if top is not None and not holding:
            verdict = self._on_top(t_s, act, top)
            if verdict is not None and verdict.event == 'raised':
                return verdict
            move_anchor = verdict.anchor if verdict is not None else None
        if above and not holding and self.counts and not self.anchored:
            # Revise the type (and segment) while active: the run's plausible majority.
            inc = _majority(self.counts)
            new = act
            if inc != act.incident and self.counts[inc] > 2 * self.confirm:
                new = Alarm(inc, None, act.onset_s)
            if new.incident == 'pack_off' and self.seg_counts:
                new = Alarm(new.incident, _majority(self.seg_counts), new.onset_s)
            self.active = new
            if (new.incident, new.segment) != (act.incident, act.segment):
                self.quiet = 0
                return Verdict('error', new.incident, new.segment, new.onset_s, 'reclassified')
            act = new
        if low:
            self.quiet += 1
        elif above:
            self.quiet = 0
        if self.quiet >= self.clear:
            self.active = None
            self.run = 0
            self.top_run = 0
            self.eased_s = None
            return Verdict('ok', act.incident, act.segment, act.onset_s, 'cleared')
        return Verdict('error', act.incident, act.segment, act.onset_s, anchor=move_anchor)

    def drop_run(self) -> None:
        """Forget the run above threshold (its shift was taken as the new reference)."""
        self.run = 0
        self.counts, self.seg_counts = {}, {}

    def _confirmed(self) -> bool:
        """Tell whether the run above threshold is long or strong enough to raise.

        Sooner than a whole confirmation only once the call is as clear as the
        plausibility gate asks of a type: half a confirmation's votes for one
        incident and, for a pack-off, for one segment (a build-up localizes
        unsteadily in its first seconds).
        """
        if self.run >= self.confirm:
            return True
        if 2 * self.run < self.confirm or self.evidence < self.confirm or not self._fits():
            return False
        return _majority(self.counts) != 'pack_off' or (
            bool(self.seg_counts) and 2 * max(self.seg_counts.values()) >= self.confirm)

    def _fits(self) -> bool:
        """Tell whether half a confirmation of the run was plausibly isolated as one type."""
        return bool(self.counts) and 2 * max(self.counts.values()) >= self.confirm

    def _on_top(self, t_s: float, act: Alarm, top: OnTop):
        """Count the on-top run; on its confirmation raise a new call or move the anchor.

        Returns None (nothing), a verdict with ``anchor`` set (move the anchor;
        the step goes on with the clearing count) or the ``raised`` verdict.
        """
        if top.easing:
            self.eased_s = t_s
        if not top.above:
            self.top_run = 0
            return None
        if self.top_run == 0:
            self.top_onset_s = t_s
            self.top_counts, self.top_seg_counts = {}, {}
            self.top_sizes.clear()
        self.top_run += 1
        self.top_sizes.append(top.size)
        if top.plausible:
            self.top_counts[top.incident] = self.top_counts.get(top.incident, 0) + 1
            if top.incident == 'pack_off':
                self.top_seg_counts[top.segment] = self.top_seg_counts.get(top.segment, 0) + 1
        if self.top_run < self.confirm:
            return None
        if top.easing:
            self.top_run = 0
            return Verdict('error', act.incident, act.segment, act.onset_s, anchor='easing')
        inc = _majority(self.top_counts) if self.top_counts else 'none'
        # A further change fits an incident once half a confirmation of its run
        # was plausibly isolated as one type; until then its run goes on (a change
        # that builds up becomes plausible as it grows).
        if inc == 'none' or 2 * self.top_counts[inc] < self.confirm:
            return None
        seg = None
        if inc == 'pack_off':
            seg = _majority(self.top_seg_counts) if self.top_seg_counts else top.segment
        self.top_run = 0
        self.quiet = 0
        if (inc, seg) == (act.incident, act.segment):      # the same call, growing
            return Verdict('error', act.incident, act.segment, act.onset_s, anchor='all')
        if (self.eased_s is not None and t_s - self.eased_s < self.settle_s
                and len(self.top_sizes) >= self.confirm
                and self.top_sizes[-1] < self.top_sizes[0]):
            # Within settle_s of the standing cause easing, a further change that has
            # shrunk over its confirmation is the observer settling from the easing
            # (its other estimates swing by up to tens of per cent of the shift that
            # ended and decay over a minute or two); it is raised once it stops
            # shrinking, or settle_s after the easing.
            return None
        self.active = Alarm(inc, seg, self.top_onset_s)
        return Verdict('error', inc, seg, self.top_onset_s, 'raised', anchor='all')
