// GPU hash table from u32 keys (e.g. linearised (z, y, x) voxel keys) to u32 values: open addressing
// with linear probing. Layout: table_keys[capacity], table_vals[capacity], capacity a power of two
// (mask = capacity - 1); a key lives in the first free or matching slot from hash(key) & mask on
// (wrapping). EMPTY = 0xFFFFFFFF marks a free slot, so it cannot be a key: insert skips such entries
// and counts them in status[status_off]. Duplicate keys keep the smallest value (atomicMin), so the
// table is the same whatever the order the invocations run in. A stored value of EMPTY reads as absent.
//   clear:  table_keys[i] = table_vals[i] = EMPTY for i < capacity; status[status_off] = 0.
//   insert: for i < n: insert (keys[keys_off + i], vals[vals_off + i]).
//   lookup: for i < n: out[out_off + i] = the value of keys[keys_off + i], or EMPTY when absent.
// n = min(count[count_off], cap) is read on the GPU. One invocation per element, 256 per workgroup;
// the workgroup grid may be split over x, y, z (linear index = x + nx * (y + ny * z)).
// Probing is lock-free: a slot's key is claimed with atomicCompareExchangeWeak and never released,
// so no invocation ever waits for another.

const EMPTY: u32 = 0xFFFFFFFFu;

struct Params {
    count_off: u32,
    cap: u32,
    mask: u32,
    keys_off: u32,
    vals_off: u32,
    out_off: u32,
    status_off: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read_write> table_keys: array<atomic<u32>>;
@group(0) @binding(2) var<storage, read_write> table_vals: array<atomic<u32>>;
// clear.
@group(0) @binding(3) var<storage, read_write> clear_status: array<u32>;
// insert, lookup.
@group(0) @binding(3) var<storage, read> count: array<u32>;
@group(0) @binding(4) var<storage, read> keys: array<u32>;
// insert.
@group(0) @binding(5) var<storage, read> vals: array<u32>;
@group(0) @binding(6) var<storage, read_write> status: array<atomic<u32>>;
// lookup.
@group(0) @binding(5) var<storage, read_write> out: array<u32>;

// MurmurHash3's 32-bit finaliser: spreads consecutive voxel keys over the table.
fn hash(k: u32) -> u32 {
    var h = k;
    h ^= h >> 16u;
    h *= 0x85EBCA6Bu;
    h ^= h >> 13u;
    h *= 0xC2B2AE35u;
    h ^= h >> 16u;
    return h;
}

fn index(gid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return gid.x + nwg.x * 256u * (gid.y + nwg.y * gid.z);
}

@compute @workgroup_size(256)
fn clear(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = index(gid, nwg);
    if (i == 0u) {
        clear_status[p.status_off] = 0u;
    }
    if (i > p.mask) {
        return;
    }
    atomicStore(&table_keys[i], EMPTY);
    atomicStore(&table_vals[i], EMPTY);
}

@compute @workgroup_size(256)
fn insert(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = index(gid, nwg);
    if (i >= min(count[p.count_off], p.cap)) {
        return;
    }
    let k = keys[p.keys_off + i];
    let v = vals[p.vals_off + i];
    if (k == EMPTY) {
        atomicAdd(&status[p.status_off], 1u);
        return;
    }
    var slot = hash(k) & p.mask;
    // At most capacity distinct keys ever arrive (n <= cap < capacity), so a free or matching slot
    // exists; the bound only guards the loop. A weak exchange may fail spuriously: then the slot
    // still reads EMPTY and is tried again.
    for (var probe = 0u; probe <= 2u * p.mask + 1u; probe++) {
        let r = atomicCompareExchangeWeak(&table_keys[slot], EMPTY, k);
        if (r.exchanged || r.old_value == k) {
            atomicMin(&table_vals[slot], v);
            return;
        }
        if (r.old_value != EMPTY) {
            slot = (slot + 1u) & p.mask;
        }
    }
}

@compute @workgroup_size(256)
fn lookup(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = index(gid, nwg);
    if (i >= min(count[p.count_off], p.cap)) {
        return;
    }
    let k = keys[p.keys_off + i];
    var r = EMPTY;
    if (k != EMPTY) {
        var slot = hash(k) & p.mask;
        for (var probe = 0u; probe <= p.mask; probe++) {
            let s = atomicLoad(&table_keys[slot]);
            if (s == k) {
                r = atomicLoad(&table_vals[slot]);
                break;
            }
            if (s == EMPTY) {
                break;
            }
            slot = (slot + 1u) & p.mask;
        }
    }
    out[p.out_off + i] = r;
}
