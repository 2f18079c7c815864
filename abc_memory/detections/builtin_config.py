"""Every parameter of the built-in detector (:mod:`abc_memory.detections.builtin` says what each stage does)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class BuiltinDetectorConfig:
    #: frames are processed at this width (aspect kept); boxes are scaled back to full size
    work_width: int = 320
    # --- skin (YCrCb after Chai & Ngan 1999, HSV rule after Saxen & Al-Hamadi 2014's survey)
    skin_cr: tuple[int, int] = (133, 173)
    skin_cb: tuple[int, int] = (77, 127)
    skin_min_luma: int = 40
    use_hsv_rule: bool = True
    #: hue (degrees) of skin: [0, hue_max] or [hue_wrap_min, 360)
    skin_hue_max: float = 50.0
    skin_hue_wrap_min: float = 335.0
    skin_sat: tuple[float, float] = (0.08, 0.85)
    skin_open_px: int = 3
    skin_close_px: int = 5
    hand_group_px: int = 9
    min_hand_area_frac: float = 0.003
    max_hands: int = 2
    #: a second hand must be at least this share of the first's area (two hands are about the same size;
    #: smaller skin-coloured pieces are something else)
    second_hand_min_ratio: float = 0.3
    # --- objects (texture saliency)
    texture_window: int = 7
    #: mean gradient magnitude (Sobel, intensities in [0, 1]) below which a neighbourhood is smooth
    smooth_threshold: float = 0.12
    object_close_px: int = 5
    min_object_area_frac: float = 0.002
    max_object_area_frac: float = 0.6
    max_objects: int = 4
    # --- sleeves: smooth regions touching the bottom border (or a side border below this height fraction)
    sleeve_side_border_from: float = 0.45
    #: a region larger than this fraction of the frame is furniture, never a sleeve
    sleeve_max_area_frac: float = 0.12
    # --- contact
    contact_dilate_px: int = 4
    min_contact_pixels: int = 12
    #: 'portable_object' / 'stationary_object' to force the contact type, None to infer it
    contact_type: str | None = None
    stationary_area_frac: float = 0.25
    border_margin_px: int = 2
    smoothing_window: int = 3
    # --- clip level: the object the hand moves (camera motion compensated by table-plane homographies)
    use_motion: bool = True
    orb_features: int = 1500
    #: skin-rule pixels are masked out of the registration's features only while they cover at most this
    #: share of the frame (a hand); a skin-coloured table or counter would leave nothing to register on
    register_skin_max_frac: float = 0.2
    # --- the hand is the skin that moves (clip level, after registration): kitchens are full of things
    # of skin colour (wood, cork, cardboard, bread, beige plastic; red and pink surfaces pass the YCrCb box
    # too, warm light pushes beige into it), and they stay where they are while the hand comes and goes
    #: skin-rule pixels are the hand only where the frame differs from the clip's background (the
    #: per-pixel median of the registered frames, each frame brought to its exposure) by more than
    #: ``foreground_threshold``; False: every skin-rule pixel is the hand (the rule alone)
    moving_skin: bool = True
    #: the background is the median of every ``background_stride``-th registered frame in
    #: [0, skin_background_until * n): the scene before the grasp (after it, the hand holds still where it
    #: grasped for half the clip and a median of the whole clip would take it for background)
    skin_background_until: float = 0.45
    background_stride: int = 1
    #: the background of a pixel is the median of its earliest ``background_samples`` frames in which the
    #: skin rule sees nothing within ``background_skin_px`` of it (the scene before the hand came there);
    #: where fewer frames are free of skin colour, of its earliest frames
    background_skin_px: int = 2
    background_samples: int = 5
    #: fewest registered frames for a background (else the rule alone decides)
    background_min_frames: int = 8
    #: colour difference (max over channels, 0-255, after a ``foreground_blur_px`` Gaussian blur) from the
    #: background above which a pixel is foreground; noise, JPEG and a pixel of registration error stay
    #: below it, a hand over a table of its own colour differs by its shading and the table's grain
    foreground_threshold: int = 18
    foreground_blur_px: int = 5
    #: ... measured against the background's range over a window of this many px (registration is good to
    #: a pixel or two and the table's print is sharp; the range keeps its edges from passing for motion)
    foreground_tolerance_px: int = 7
    #: a pixel is foreground only if it is also foreground in a neighbouring frame: a motion-blurred frame
    #: (a fast head turn) differs from the background along every edge, for that one frame
    foreground_persist: bool = True
    #: a frame's exposure gain is measured on the pixels the skin rule does not take, unless they are less
    #: than this share of the frame (a skin-coloured table): then on all (the median copes with the hand)
    gain_min_plain_share: float = 0.2
    #: the foreground is grown by this many px (work resolution) before it gates the skin rule: a hand over
    #: a surface of its own colour differs from it in patches
    foreground_grow_px: int = 3
    #: the hand's colour, learnt per clip from the arm entering the view: in the frames before
    #: ``hand_model_until * n`` the largest moving skin region is the arm; where it reaches the frame border
    #: its pixels farther than ``hand_distal_frac`` of its reach from the border are the hand (the fingers
    #: and palm, not a sleeve), elsewhere all of it. A Gaussian in chromaticity (r, g = R, G / (R + G + B):
    #: shading changes intensity, not chromaticity) fitted to them (median, then the covariance of the
    #: pixels within ``hand_colour_max_sigma``) decides: a moving pixel is the hand when it lies within
    #: ``hand_colour_max_sigma`` (Mahalanobis) of it and is at least ``hand_min_intensity`` bright (R + G + B,
    #: 0-765), whatever the fixed rule says: a pink, white or red sleeve under warm light passes the rule,
    #: dark skin in warm light may fail it. False: the rule and the motion alone
    hand_colour_model: bool = True
    hand_model_until: float = 0.45
    hand_distal_frac: float = 0.6
    hand_colour_max_sigma: float = 3.0
    #: least standard deviation of the chromaticity model along any axis
    hand_colour_min_sd: float = 0.008
    hand_min_intensity: int = 90
    #: fewest pixels for the model; at most about this many from one frame
    hand_model_min_pixels: int = 200
    hand_model_frame_pixels: int = 150
    #: the hand's pixels are taken from its interior (eroded by a disk this many px across: a rim blends
    #: with what lies behind it), and of those the ones the skin rule takes, while they are at least this
    #: share of them (dark skin in warm light may fail the rule: then all)
    hand_model_erode_px: int = 5
    hand_model_rule_share: float = 0.5
    #: the hand mask is opened with a disk this many px across: blends along a sleeve's or an object's rim
    #: take on a skin-like chromaticity in a line a pixel or two wide
    hand_open_px: int = 5
    #: chromaticity is taken of the frame blurred by a Gaussian this many px across
    hand_colour_blur_px: int = 3
    #: a moving region within this many px of the frame border enters the view there (an arm); 4 (was 8
    #: with the frame border alone) was best on the tuning seed once measured from the covered region
    arm_entry_px: int = 4
    #: ... of the border of the region where the clip's background is known (the foreground is eroded
    #: at the rim of the warped background's coverage and never reaches the frame border itself, so
    #: without this the colour model never fitted); False: of the frame border only
    arm_entry_from_cover: bool = True
    ransac_px: float = 3.0
    min_inliers: int = 25
    #: background = median of the registered frames in [0, background_until * n)
    background_until: float = 0.45
    #: after the manipulation = median of the registered frames in [after_from * n, n)
    after_from: float = 0.88
    #: colour change (max over channels, 0-255) between background and after that counts as moved
    change_threshold: int = 40
    change_open_px: int = 3
    min_moved_area_frac: float = 0.002
    #: background pixels within this distance (px) of skin in a frame are not taken from that frame
    #: (0: off; on the synthetic clips it removed hand ghosts but also real background, net worse)
    background_hand_px: int = 0
    #: erosion radius (px) that separates the arm from the object it holds before labelling
    split_px: int = 2
    #: skin within this distance (px) of the moved region at the end is the part of the hand holding it
    hold_px: int = 6
    #: a hand touches the moved object when this many of its skin pixels lie over the object's
    #: footprint (the fingers occlude it), after dilating the hand by ``moved_contact_dilate_px``
    moved_contact_pixels: int = 10
    moved_contact_dilate_px: int = 6
    #: the object has started to move from the first frame where the running median (over
    #: ``motion_onset_frames``) of the fraction of its footprint that differs from the background
    #: (not counting skin) exceeds ``motion_onset_frac``
    motion_onset_frac: float = 0.1
    motion_onset_frames: int = 5
    #: contact starts at most this many frames before the object starts to move (grasp, then lift: the
    #: hand passes over the object in the image before it touches it, so overlap alone fires early)
    grasp_lead_frames: int = 6
    #: with a moved object, per-frame sleeve/side analysis runs on every n-th frame and is voted
    side_vote_stride: int = 5
    # --- contact onset from the hand coming to rest (table-registered hand masks)
    #: contact starts when the hand stops moving after its reach: the first frame after the reach where
    #: the hand mask, registered onto the previous frame, changes by less than ``rest_change`` (XOR over
    #: union); None: onset from the object's motion only (``grasp_lead_frames``)
    use_hand_rest: bool = True
    #: the hand masks compared for the reach and the rest are closed with a disk this many px across and
    #: their holes filled (a mask learnt per clip has a ragged rim that changes from frame to frame; 0: off)
    rest_mask_close_px: int = 9
    rest_change: float = 0.07
    #: the change is measured from each frame to the one ``rest_span`` frames later (the hand stays
    #: still from the onset on; a span over 1 also sees the slow end of the fingers' closing)
    rest_span: int = 2
    #: ... or less than this share of the reach's change, if that is more (fast clips: the hand's
    #: motion per frame scales with the frame rate)
    rest_frac: float = 0.15
    #: ... or less than this many times the change at the hand's stillest after the reach (the 20th
    #: percentile: a mask's rim flickers from frame to frame), if that is more; 0: off
    rest_noise_factor: float = 1.3
    #: ... but never above this (a hand that never stops after its reach has no stillest moment)
    rest_noise_max: float = 0.2
    #: the reach is the frame of largest hand-mask change (mean over ``reach_window`` frames) among
    #: frames whose hands do not touch the frame border (a hand entering the view changes a lot too)
    reach_window: int = 3
    #: ... a hand that touches the border counts as entering only while it reaches less than this many px
    #: (work resolution) into the view (0: any hand touching the border is entering)
    enter_depth_px: int = 40
    #: a reach weaker than this (XOR over union) is no reach: fall back to the object's motion onset
    min_reach_change: float = 0.2
    #: other local maxima of the change reaching this share of the largest are reaches too (at most
    #: ``max_reaches``, in ``reach_order``); ``rest_choice`` picks the grasp among their rests
    reach_rel: float = 0.5
    #: True: "the largest" is the largest local maximum. Right after the hand comes into view its mask
    #: changes the most, on a falling edge that is no reach (a hand that enters far into the view at once);
    #: measured against it the real reach falls short of ``reach_rel`` and no reach is found (the clip falls
    #: back to the object's motion). False (default): the largest change of any frame. Off until the object
    #: found for those clips is right: on tuning seed 0 it gave 3 more grasps, each with a wrong object box
    #: (benchmarks/extraction.py, row ``builtin@candidate``)
    reach_top_of_peaks: bool = False
    max_reaches: int = 6
    #: the reaches are taken earliest first (``"first"``: a grasp comes before the object moves, and the
    #: hand's rest after it has moved the object also ends next to a moved object) or strongest first
    #: (``"strongest"``); with ``rest_choice = "tip_change"`` the order only breaks ties
    reach_order: str = "first"
    #: which of the candidate rests is the grasp: ``"first"`` (the first, in ``reach_order``, next to which
    #: something was moved) or ``"tip_change"`` (of those, the one whose hand tip covers the largest share
    #: of pixels that changed between the reference frame and the end, by more than ``rest_choice_margin``)
    rest_choice: str = "tip_change"
    rest_choice_margin: float = 0.0
    # --- the object at rest (with a rest onset): seen in a reference frame before the hand reaches it
    #: the reference frame is the latest one before the onset whose hand lies farther than this (px,
    #: work resolution) from the hand at the onset
    reference_clear_px: int = 15
    #: the hand at the onset is its tip: the pixels within this geodesic distance (px, work resolution)
    #: of the mask's far end from where it enters the view (a bare forearm passes for skin, and the
    #: object is at the fingers, not along the arm); 0: the whole mask
    hand_tip_px: int = 30
    #: the object's footprint is what differs (``change_threshold``) between the reference frame and the
    #: median of the clip's last ``end_frames`` frames (the object has been moved), within
    #: ``search_px`` of the hand at the onset
    end_frames: int = 5
    search_px: int = 40
    #: ... taken at least this many frames after the onset (the object needs time to be moved)
    end_gap_frames: int = 5
    #: end frames are brought to the reference frame's exposure (per-channel median gain over the table)
    match_exposure: bool = True
    #: both images are blurred (Gaussian, this size in px) before the change test: registration is
    #: good to a pixel or two, the table's fine print is not
    change_blur_px: int = 3
    #: the colour test runs over the convex hull of the change and the hand at the onset (a uniform
    #: object changes along its edges only); False: over those pixels grown by ``object_grow_px``
    use_hull: bool = True
    #: the object's colours are those of the changed pixels seen both in the reference frame and at the
    #: end (False: those of the whole hull)
    model_from_change: bool = True
    #: ... plus, under the hand at the onset, pixels of colours rare in the ring that the end frames do
    #: not show unchanged (the held part, hidden under the hand at the end)
    held_part_colours: bool = True
    #: ... rare against the ring and against the rest of the table in view (unchanged pixels outside the
    #: hull; False: the ring only), by this factor (the hand's footprint is small and holds table too)
    held_table_model: bool = True
    held_colour_ratio: float = 3.0
    #: the object's colours are grown from the hull over connected pixels within this distance (px; 0: off)
    grow_px: int = 40
    #: holes in the object mask are filled
    fill_holes: bool = True
    #: smallest object (share of the frame; a spatula's handle is thin)
    min_held_area_frac: float = 0.0005
    #: the mask is eroded by this many px (work resolution) at the end, as its rim is colour blends
    #: (0: off; 1 made no difference on the synthetic clips)
    edge_erode_px: int = 0
    #: changed regions that reach the frame border (the arm at the end) are left out, unless nothing
    #: else changed near the hand
    drop_arm: bool = True
    #: changed pieces within this distance (px) of the arm, or of the reference frame's hand (+5), are
    #: the arm too
    arm_grow_px: int = 6
    #: ... except within this distance (px) of the hand at the onset, where arm and object touch
    arm_keep_px: int = 10
    #: the object is what (after the colour test) touches pixels within ``touch_px`` of the hand at the
    #: onset that are next to the change or on the held part
    touch_px: int = 12
    #: colour test: the hull grown by ``object_grow_px``; colours (``colour_bins`` per channel) that are
    #: ``colour_ratio`` times denser in the object's pixels than in a ring ``ring_px`` wide around the
    #: hull (the table next to the object) are the object's
    object_grow_px: int = 3
    ring_px: int = 12
    #: the ring holds unchanged pixels only (the table, not the moved object's far side)
    ring_unchanged: bool = True
    colour_bins: int = 8
    colour_ratio: float = 1.5
    #: the hand's side is where it is (left / right half of the view) in the frames before its reach,
    #: when there are at least this many with one hand
    min_side_frames: int = 3
    #: after the onset, a hand stays in contact while its box overlaps the object box grown by this share
    contact_box_grow: float = 0.2
    #: ... and only through its first run of contact frames (gaps of up to ``single_grasp_gap`` frames
    #: bridged): the clip path finds one grasp (False: every frame whose boxes overlap after the onset)
    single_grasp: bool = True
    single_grasp_gap: int = 5
    #: ... held by one hand through the run: the side of the run's first contact frame. A contact of the
    #: other side (a second, spurious hand region over the object) is no contact, and a frame inside the
    #: run where that hand is seen is contact (its box flickers out of the grown object box), so the run
    #: is one event (False: either side, and the run's gaps stay gaps)
    single_grasp_one_hand: bool = True
    # --- long recordings (builtin_stream): the clip path runs on bounded spans of hand activity
    #: a source of at most this many frames is one span (a clip is detected as ``detect`` does); a
    #: longer hand episode is cut into spans of this many frames
    span_max_frames: int = 300
    #: consecutive spans of one long episode overlap by this many frames (a grasp near a cut is whole in one)
    span_overlap_frames: int = 90
    #: frames before the first hand of an episode that its span starts with (the object before the reach)
    span_pad_before: int = 30
    #: frames after the last hand of an episode that its span keeps
    span_pad_after: int = 15
    #: an episode goes on through at most this many frames without a hand
    span_max_gap: int = 10
    #: a scene cut ends an episode: consecutive 32x18 grey thumbnails differing by more than this mean
    #: absolute grey level (0-255); head motion within a take stays well below (measured on the
    #: synthetic recordings, see builtin_stream)
    cut_threshold: float = 25.0
    #: an event within this many frames of an event of the same hand from an overlapping span is the same
    span_dedupe_frames: int = 15
