"""Writes a fabricated, tiny nuScenes dataset in the official layout plus fabricated prediction files.

    python3 tools/nuscenes_fixture/make_fixture.py        (plain python + numpy; deterministic)

Output, under tests/data/nuscenes-fake/:
  v1.0-mini/*.json      the 13 tables the devkit loads (only the fields it and bevdilation read, plus the usual ones)
  maps/fake.png         an empty placeholder (the devkit only checks that the map file exists)
  predictions/*.json    one results file per case (see CASES); bad-input files under predictions/bad/

Scenes: scene-0103 (6 samples, one 2 s gap between samples 3 and 4) and scene-0916 (4 samples) are the devkit's
`mini_val`; scene-0061 (2 samples) is in `mini_train`, so a results file for it is "another split". Per sample a key
LIDAR_TOP and CAM_FRONT reading (different ego poses: the class ranges are measured from LIDAR_TOP's) and one LIDAR_TOP
sweep (not a key frame, with a far-away ego pose that must not be used). Objects of every detection class except
trailer (so one class has no GT) move along tracks through their scene; some are seen once (no velocity), some have no
LiDAR/radar points in some samples, some have no attribute, some lie beyond their class range, and scene-0103 holds a
bicycle rack with bicycles and a motorcycle parked in it (filtered) next to one just outside (kept).
"""
import hashlib
import json
import math
import os

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
OUT = os.path.normpath(os.path.join(HERE, '..', '..', 'tests', 'data', 'nuscenes-fake'))
VERSION = 'v1.0-mini'

CLASSES = ['car', 'truck', 'bus', 'trailer', 'construction_vehicle', 'pedestrian', 'motorcycle', 'bicycle',
           'traffic_cone', 'barrier']
CLASS_RANGE = {'car': 50, 'truck': 50, 'bus': 50, 'trailer': 50, 'construction_vehicle': 50, 'pedestrian': 40,
               'motorcycle': 40, 'bicycle': 40, 'traffic_cone': 30, 'barrier': 30}
# detection class -> the categories used for it here (bus has two in nuScenes, pedestrian four)
CATEGORY_OF = {'car': ['vehicle.car'], 'truck': ['vehicle.truck'], 'bus': ['vehicle.bus.rigid', 'vehicle.bus.bendy'],
               'construction_vehicle': ['vehicle.construction'],
               'pedestrian': ['human.pedestrian.adult', 'human.pedestrian.child',
                              'human.pedestrian.construction_worker', 'human.pedestrian.police_officer'],
               'motorcycle': ['vehicle.motorcycle'], 'bicycle': ['vehicle.bicycle'],
               'traffic_cone': ['movable_object.trafficcone'], 'barrier': ['movable_object.barrier']}
OTHER_CATEGORIES = ['vehicle.trailer', 'static_object.bicycle_rack', 'vehicle.emergency.police',
                    'human.pedestrian.stroller', 'animal']
ATTRIBUTES = ['pedestrian.moving', 'pedestrian.sitting_lying_down', 'pedestrian.standing', 'cycle.with_rider',
              'cycle.without_rider', 'vehicle.moving', 'vehicle.parked', 'vehicle.stopped']
REL_ATTRIBUTES = {'pedestrian': ATTRIBUTES[0:3], 'bicycle': ATTRIBUTES[3:5], 'motorcycle': ATTRIBUTES[3:5],
                  'barrier': [], 'traffic_cone': []}
for c in ['car', 'bus', 'construction_vehicle', 'trailer', 'truck']:
    REL_ATTRIBUTES[c] = ATTRIBUTES[5:8]
DEFAULT_ATTRIBUTE = {'car': 'vehicle.parked', 'pedestrian': 'pedestrian.moving', 'trailer': 'vehicle.parked',
                     'truck': 'vehicle.parked', 'bus': 'vehicle.moving', 'motorcycle': 'cycle.without_rider',
                     'construction_vehicle': 'vehicle.parked', 'bicycle': 'cycle.without_rider', 'barrier': '',
                     'traffic_cone': ''}
SIZES = {'car': (1.9, 4.6, 1.7), 'truck': (2.5, 7.0, 3.0), 'bus': (2.9, 11.0, 3.4),
         'construction_vehicle': (2.8, 6.5, 3.2), 'pedestrian': (0.7, 0.7, 1.75), 'motorcycle': (0.8, 2.1, 1.5),
         'bicycle': (0.6, 1.7, 1.3), 'traffic_cone': (0.4, 0.4, 1.0), 'barrier': (2.5, 0.5, 1.0)}

# (name, number of samples, time steps between samples in s)
SCENES = [('scene-0103', 6, [0.5, 0.5, 0.5, 2.0, 0.5]), ('scene-0916', 4, [0.5, 0.5, 0.5]), ('scene-0061', 2, [0.5])]
MINI_VAL = ['scene-0103', 'scene-0916']


def token(*parts):
    return hashlib.md5('/'.join(str(p) for p in parts).encode()).hexdigest()


def r(x, nd=4):
    return round(float(x), nd)


def quat_yaw(yaw, tilt=0.0):
    """Quaternion w, x, y, z of yaw about z, optionally preceded by a small roll `tilt` about x."""
    qz = np.array([math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)])
    qx = np.array([math.cos(tilt / 2), math.sin(tilt / 2), 0, 0])
    return qmul(qz, qx)


def qmul(a, b):
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw])


def build_dataset(rng):
    t = {name: [] for name in ['category', 'attribute', 'visibility', 'instance', 'sensor', 'calibrated_sensor',
                               'ego_pose', 'log', 'scene', 'sample', 'sample_data', 'sample_annotation', 'map']}
    cat_token = {}
    for c in sum(CATEGORY_OF.values(), []) + OTHER_CATEGORIES:
        cat_token[c] = token('category', c)
        t['category'].append({'token': cat_token[c], 'name': c, 'description': c})
    attr_token = {a: token('attribute', a) for a in ATTRIBUTES}
    t['attribute'] = [{'token': attr_token[a], 'name': a, 'description': a} for a in ATTRIBUTES]
    t['visibility'] = [{'token': str(i), 'level': lvl, 'description': lvl}
                       for i, lvl in enumerate(['v0-40', 'v40-60', 'v60-80', 'v80-100'], 1)]
    sensors = [('LIDAR_TOP', 'lidar'), ('CAM_FRONT', 'camera')]
    for ch, mod in sensors:
        t['sensor'].append({'token': token('sensor', ch), 'channel': ch, 'modality': mod})
    calib = {}
    for ch, mod in sensors:
        calib[ch] = token('calibrated_sensor', ch)
        t['calibrated_sensor'].append({
            'token': calib[ch], 'sensor_token': token('sensor', ch),
            'translation': [0.94, 0.0, 1.84] if mod == 'lidar' else [1.70, 0.02, 1.51],
            'rotation': [0.7071, 0.0, 0.0, -0.7071] if mod == 'lidar' else [0.5, -0.5, 0.5, -0.5],
            'camera_intrinsic': [] if mod == 'lidar' else [[1266.4, 0.0, 816.3], [0.0, 1266.4, 491.5], [0, 0, 1]]})

    annotations_by_instance = {}
    for si, (scene_name, n_samples, steps) in enumerate(SCENES):
        log_tok = token('log', scene_name)
        t['log'].append({'token': log_tok, 'logfile': 'fake-' + scene_name, 'vehicle': 'n015',
                         'date_captured': '2018-07-24', 'location': 'singapore-onenorth'})
        times = np.concatenate([[0.0], np.cumsum(steps)])
        t0 = 1532402927600000 + si * 10 ** 9
        stamps = [int(t0 + round(x * 1e6)) for x in times]
        sample_tokens = [token('sample', scene_name, k) for k in range(n_samples)]
        scene_tok = token('scene', scene_name)
        t['scene'].append({'token': scene_tok, 'log_token': log_tok, 'nbr_samples': n_samples,
                           'first_sample_token': sample_tokens[0], 'last_sample_token': sample_tokens[-1],
                           'name': scene_name, 'description': 'fabricated'})
        # Ego drives along a gentle curve.
        origin = np.array([300.0 + 500 * si, 800.0 + 100 * si])
        heading0 = 0.3 + si
        ego = []
        for k in range(n_samples):
            yaw = heading0 + 0.05 * times[k]
            pos = origin + 4.0 * times[k] * np.array([math.cos(yaw), math.sin(yaw)])
            ego.append((pos, yaw))
        for k in range(n_samples):
            t['sample'].append({'token': sample_tokens[k], 'timestamp': stamps[k], 'scene_token': scene_tok,
                                'prev': sample_tokens[k - 1] if k > 0 else '',
                                'next': sample_tokens[k + 1] if k + 1 < n_samples else ''})
            pos, yaw = ego[k]
            readings = [('LIDAR_TOP', True, 0, pos, yaw), ('CAM_FRONT', True, 12000, pos + [0.3, -0.2], yaw + 0.01),
                        ('LIDAR_TOP', False, -50000, pos + [40.0, 30.0], yaw + 1.0)]
            for ch, key, dt, p, y in readings:
                sd_tok = token('sample_data', scene_name, k, ch, key)
                pose_tok = token('ego_pose', scene_name, k, ch, key)
                t['ego_pose'].append({'token': pose_tok, 'timestamp': stamps[k] + dt,
                                      'translation': [r(p[0]), r(p[1]), 0.0],
                                      'rotation': [r(v, 8) for v in quat_yaw(y)]})
                ext = 'pcd.bin' if ch.startswith('LIDAR') else 'jpg'
                folder = 'samples' if key else 'sweeps'
                t['sample_data'].append({
                    'token': sd_tok, 'sample_token': sample_tokens[k], 'ego_pose_token': pose_tok,
                    'calibrated_sensor_token': calib[ch], 'timestamp': stamps[k] + dt,
                    'fileformat': 'pcd' if ext == 'pcd.bin' else 'jpg', 'is_key_frame': key,
                    'height': 0 if ext == 'pcd.bin' else 900, 'width': 0 if ext == 'pcd.bin' else 1600,
                    'filename': f'{folder}/{ch}/fake__{ch}__{stamps[k] + dt}.{ext}', 'prev': '', 'next': ''})

        # Objects: (class or category, first sample, number of samples, ego-relative start, velocity, yaw).
        objects = []
        for cls in CLASSES:
            if cls == 'trailer':
                continue
            n_obj = 3 if cls in ('car', 'pedestrian') else 2
            for j in range(n_obj):
                first = int(rng.integers(0, n_samples))
                length = int(rng.integers(1, n_samples - first + 1))
                dist = rng.uniform(3.0, CLASS_RANGE[cls] * 1.15)  # some beyond the class range
                ang = rng.uniform(-math.pi, math.pi)
                speed = 0.0 if cls in ('traffic_cone', 'barrier') or rng.random() < 0.3 else rng.uniform(0.5, 8.0)
                objects.append((cls, first, length, dist, ang, speed, rng.uniform(-math.pi, math.pi)))
        objects.append(('vehicle.emergency.police', 0, n_samples, 12.0, 0.5, 3.0, 0.2))
        objects.append(('animal', 0, 1, 8.0, -1.0, 0.0, 0.0))
        objects.append(('vehicle.trailer', 0, n_samples, 20.0, 2.0, 0.0, 1.0))  # trailer: not a detection class here
        if scene_name == 'scene-0103':
            # A bicycle rack 10 m ahead-left of the first pose, with two bicycles and a motorcycle inside, one outside.
            objects.append(('static_object.bicycle_rack', 0, n_samples, 10.0, 0.8, 0.0, 0.4))
            objects.append(('rack_bicycle', 0, n_samples, 10.0, 0.8, 0.0, 0.4, (0.8, 0.0)))
            objects.append(('rack_bicycle', 0, n_samples, 10.0, 0.8, 0.0, 0.4, (-1.9, 0.3)))
            objects.append(('rack_motorcycle', 0, n_samples, 10.0, 0.8, 0.0, 0.4, (1.5, -0.2)))
            objects.append(('rack_bicycle', 0, n_samples, 10.0, 0.8, 0.0, 0.4, (3.6, 0.0)))  # outside (l = 6)
            objects.append(('human.pedestrian.adult', 0, n_samples, 10.0, 0.8, 0.0, 0.4, (0.0, 0.4)))  # not a cycle

        pos0, yaw0 = ego[0]
        for oi, obj in enumerate(objects):
            kind, first, length, dist, ang, speed, oyaw = obj[:7]
            offset = obj[7] if len(obj) > 7 else None
            if kind in CATEGORY_OF:
                cls = kind
                category = CATEGORY_OF[cls][oi % len(CATEGORY_OF[cls])]
            elif kind.startswith('rack_'):
                cls = kind[len('rack_'):]
                category = CATEGORY_OF[cls][0]
            else:
                cls = None
                category = kind
            size = np.array(SIZES.get(cls, (2.0, 6.0, 1.5) if 'rack' in category else (1.0, 1.5, 1.2)))
            if cls is not None:
                size = size * rng.uniform(0.85, 1.15, 3)
            start = pos0 + dist * np.array([math.cos(yaw0 + ang), math.sin(yaw0 + ang)])
            if offset is not None:  # placed in the rack's own frame
                start = start + offset[0] * np.array([math.cos(oyaw), math.sin(oyaw)]) + \
                    offset[1] * np.array([-math.sin(oyaw), math.cos(oyaw)])
            vel = speed * np.array([math.cos(oyaw), math.sin(oyaw)])
            inst_tok = token('instance', scene_name, oi)
            ann_toks = [token('ann', scene_name, oi, k) for k in range(first, first + length)]
            t['instance'].append({'token': inst_tok, 'category_token': cat_token[category],
                                  'nbr_annotations': length, 'first_annotation_token': ann_toks[0],
                                  'last_annotation_token': ann_toks[-1]})
            for n, k in enumerate(range(first, first + length)):
                p = start + vel * times[k]
                z = 1.0 + 0.1 * rng.standard_normal()
                tilt = 0.02 * rng.standard_normal() if oi % 4 == 0 else 0.0
                attrs = []
                rel = REL_ATTRIBUTES.get(cls, [])
                if rel and rng.random() > 0.15:  # ~15 % of boxes miss their attribute, as in nuScenes
                    attrs = [attr_token[rel[int(rng.integers(0, len(rel)))]]]
                lidar = int(rng.integers(0, 3)) if rng.random() < 0.2 else int(rng.integers(1, 400))
                radar = int(rng.integers(0, 2)) if rng.random() < 0.5 else int(rng.integers(0, 10))
                if category == 'static_object.bicycle_rack' or offset is not None:
                    lidar = max(lidar, 5)
                t['sample_annotation'].append({
                    'token': ann_toks[n], 'sample_token': sample_tokens[k], 'instance_token': inst_tok,
                    'visibility_token': str(int(rng.integers(1, 5))), 'attribute_tokens': attrs,
                    'translation': [r(p[0]), r(p[1]), r(z)], 'size': [r(s, 3) for s in size],
                    'rotation': [r(v, 8) for v in quat_yaw(oyaw + 0.01 * k, tilt)],
                    'prev': ann_toks[n - 1] if n > 0 else '', 'next': ann_toks[n + 1] if n + 1 < length else '',
                    'num_lidar_pts': lidar, 'num_radar_pts': radar})
            annotations_by_instance[inst_tok] = ann_toks
    t['map'] = [{'token': token('map', 0), 'log_tokens': [l['token'] for l in t['log']], 'category': 'semantic_prior',
                 'filename': 'maps/fake.png'}]
    return t


def gt_boxes(t, scenes):
    """Per sample (table order) of the given scenes: its annotations of detection classes as result-like dicts."""
    cat_name = {c['token']: c['name'] for c in t['category']}
    inst_cat = {i['token']: cat_name[i['category_token']] for i in t['instance']}
    attr_name = {a['token']: a['name'] for a in t['attribute']}
    det_of = {c: d for d, cs in CATEGORY_OF.items() for c in cs}
    scene_of = {s['token']: s['name'] for s in t['scene']}
    stamp = {s['token']: s['timestamp'] for s in t['sample']}
    anns = {a['token']: a for a in t['sample_annotation']}
    out = {}
    for s in t['sample']:
        if scene_of[s['scene_token']] in scenes:
            out[s['token']] = []
    for a in t['sample_annotation']:
        if a['sample_token'] not in out:
            continue
        name = det_of.get(inst_cat[a['instance_token']])
        if name is None:
            continue
        first = anns[a['prev']] if a['prev'] else a
        last = anns[a['next']] if a['next'] else a
        dt = 1e-6 * stamp[last['sample_token']] - 1e-6 * stamp[first['sample_token']]
        vel = [0.0, 0.0] if dt == 0 else [(last['translation'][i] - first['translation'][i]) / dt for i in range(2)]
        out[a['sample_token']].append({
            'translation': list(a['translation']), 'size': list(a['size']), 'rotation': list(a['rotation']),
            'velocity': vel, 'detection_name': name,
            'attribute_name': attr_name[a['attribute_tokens'][0]] if a['attribute_tokens'] else DEFAULT_ATTRIBUTE[name]})
    return out


def yaw_of(q):
    w, x, y, z = q
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def make_box(token_, b, score, **kw):
    out = {'sample_token': token_, 'translation': [r(v) for v in b['translation']],
           'size': [r(v, 3) for v in b['size']], 'rotation': [r(v, 6) for v in b['rotation']],
           'velocity': [r(v) for v in b['velocity']], 'detection_name': b['detection_name'],
           'detection_score': r(score, 5), 'attribute_name': b['attribute_name']}
    out.update(kw)
    return out


def perturb(rng, b, sigma):
    c = dict(b)
    d = rng.standard_normal(2) * sigma
    c['translation'] = [b['translation'][0] + d[0], b['translation'][1] + d[1], b['translation'][2] + 0.2 * d[0]]
    c['size'] = [s * math.exp(0.1 * rng.standard_normal()) for s in b['size']]
    yaw = yaw_of(b['rotation']) + 0.3 * rng.standard_normal() + (math.pi if rng.random() < 0.15 else 0.0)
    c['rotation'] = list(quat_yaw(yaw))
    c['velocity'] = [v + 0.7 * rng.standard_normal() for v in b['velocity']]
    rel = REL_ATTRIBUTES[b['detection_name']]
    if rel and rng.random() < 0.3:
        c['attribute_name'] = rel[int(rng.integers(0, len(rel)))]
    return c


def random_box(rng, token_, ego_xy, cls=None, dist=None):
    cls = cls or CLASSES[int(rng.integers(0, len(CLASSES)))]
    dist = rng.uniform(1.0, 55.0) if dist is None else dist
    ang = rng.uniform(-math.pi, math.pi)
    size = SIZES.get(cls, (2.3, 10.0, 3.5))
    return {'translation': [ego_xy[0] + dist * math.cos(ang), ego_xy[1] + dist * math.sin(ang), 1.0],
            'size': [s * rng.uniform(0.8, 1.2) for s in size], 'rotation': list(quat_yaw(rng.uniform(-3, 3))),
            'velocity': list(rng.standard_normal(2)), 'detection_name': cls, 'attribute_name': DEFAULT_ATTRIBUTE[cls]}


def sigma_draw(rng):
    return [0.05, 0.2, 0.4, 0.8, 1.5, 3.0][int(rng.integers(0, 6))]


def cases(t, rng):
    gt = gt_boxes(t, MINI_VAL)
    lidar_pose = {}
    poses = {p['token']: p for p in t['ego_pose']}
    for sd in t['sample_data']:
        if sd['is_key_frame'] and 'LIDAR_TOP' in sd['filename']:
            lidar_pose[sd['sample_token']] = poses[sd['ego_pose_token']]['translation']
    tokens = list(gt)
    out = {}

    def noisy(tok, b, scale=1.0):
        s = sigma_draw(rng)
        return make_box(tok, perturb(rng, b, s * scale), math.exp(-s) * rng.uniform(0.6, 1.0))

    out['perfect'] = {tok: [make_box(tok, b, rng.uniform(0.05, 1.0)) for b in gt[tok]] for tok in tokens}
    out['noisy'] = {}
    for tok in tokens:
        boxes = [noisy(tok, b) for b in gt[tok]]
        boxes += [make_box(tok, random_box(rng, tok, lidar_pose[tok]), rng.uniform(0.0, 0.6)) for _ in range(4)]
        out['noisy'][tok] = boxes
    out['missed'] = {tok: [noisy(tok, b) for b in gt[tok] if rng.random() < 0.5 and b['detection_name'] != 'truck']
                     for tok in tokens}
    out['duplicates'] = {}
    for tok in tokens:
        boxes = []
        for b in gt[tok]:
            s = rng.uniform(0.2, 1.0)
            boxes.append(make_box(tok, b, s))
            dup = perturb(rng, b, 0.3)
            # Half the duplicates score above the better-placed original.
            boxes.append(make_box(tok, dup, s * (1.2 if rng.random() < 0.5 else 0.8)))
        out['duplicates'][tok] = boxes
    out['wrong_class'] = {}
    for tok in tokens:
        boxes = []
        for b in gt[tok]:
            c = noisy(tok, b, 0.5)
            if rng.random() < 0.35:
                c['detection_name'] = CLASSES[int(rng.integers(0, len(CLASSES)))]
                c['attribute_name'] = DEFAULT_ATTRIBUTE[c['detection_name']]
            boxes.append(c)
        out['wrong_class'][tok] = boxes
    out['beyond_range'] = {}
    for tok in tokens:
        boxes = [make_box(tok, b, rng.uniform(0.1, 0.9)) for b in gt[tok]]
        for cls in CLASSES:
            rng_ = CLASS_RANGE[cls]
            for f, score in [(1.02, 0.95), (0.97, 0.93)] + ([(1.3, 0.99)] if cls == 'car' else []):
                boxes.append(make_box(tok, random_box(rng, tok, lidar_pose[tok], cls, rng_ * f), score))
        out['beyond_range'][tok] = boxes
    out['low_score_noise'] = {}
    for tok in tokens:
        boxes = [make_box(tok, perturb(rng, b, 0.1), rng.uniform(0.5, 1.0)) for b in gt[tok]]
        for j in range(25):
            extra = {'num_pts': 0} if j % 5 == 0 else {}
            boxes.append(make_box(tok, random_box(rng, tok, lidar_pose[tok]), rng.uniform(0.0, 0.3), **extra))
        out['low_score_noise'][tok] = boxes
    # Predicted cycles in the rack: the devkit filters predictions there too.
    rack_sample = tokens[0]
    for b in gt[rack_sample]:
        if b['detection_name'] in ('bicycle', 'motorcycle'):
            out['low_score_noise'][rack_sample].append(make_box(rack_sample, b, 0.97))
    out['equal_scores'] = {}
    for tok in reversed(tokens):  # file order differs from the split order: ties follow the file
        boxes = []
        for b in gt[tok]:
            boxes.append(make_box(tok, perturb(rng, b, 0.6), 0.5))
            if rng.random() < 0.4:
                boxes.append(make_box(tok, perturb(rng, b, 0.6), 0.5))
        boxes += [make_box(tok, random_box(rng, tok, lidar_pose[tok]), 0.5) for _ in range(3)]
        out['equal_scores'][tok] = boxes
    # "Empty": the devkit cannot evaluate a file without any box (its filter asserts one exists), so one box
    # beyond every class range stands in; after filtering no prediction is left.
    out['empty'] = {tok: [] for tok in tokens}
    far = random_box(rng, tokens[0], lidar_pose[tokens[0]], 'car', 80.0)
    out['empty'][tokens[0]] = [make_box(tokens[0], far, 0.5)]
    return out


def bad_inputs(t, rng):
    gt_train = gt_boxes(t, ['scene-0061'])
    other = {tok: [make_box(tok, b, 0.9) for b in boxes] for tok, boxes in gt_train.items()}
    gt = gt_boxes(t, MINI_VAL)
    unknown = {tok: [make_box(tok, b, 0.9) for b in boxes] for tok, boxes in gt.items()}
    first = next(iter(unknown))
    unknown[first][0]['detection_name'] = 'spaceship'
    return {'other_split': other, 'unknown_class': unknown}


def dump(path, obj, indent=None):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, 'w') as f:
        json.dump(obj, f, indent=indent, separators=(',', ':') if indent is None else None)
        f.write('\n')


def main():
    rng = np.random.default_rng(20190601)
    t = build_dataset(rng)
    for name, rows in t.items():
        dump(os.path.join(OUT, VERSION, name + '.json'), rows, indent=0)
    os.makedirs(os.path.join(OUT, 'maps'), exist_ok=True)
    open(os.path.join(OUT, 'maps', 'fake.png'), 'wb').close()
    meta = {'use_camera': True, 'use_lidar': True, 'use_radar': False, 'use_map': False, 'use_external': False}
    for name, results in cases(t, rng).items():
        dump(os.path.join(OUT, 'predictions', name + '.json'), {'meta': meta, 'results': results})
    for name, results in bad_inputs(t, rng).items():
        dump(os.path.join(OUT, 'predictions', 'bad', name + '.json'), {'meta': meta, 'results': results})
    with open(os.path.join(OUT, 'predictions', 'bad', 'malformed.json'), 'w') as f:
        f.write('{"meta": {}, "results": {"%s": [{"sample_token": "x", "translation": [1.0, 2.0,' % token('x'))
    print('wrote', OUT)


if __name__ == '__main__':
    main()
