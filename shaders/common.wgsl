// Shared by every kernel. The constants above this file (KEY_LEN, BLOCK, ...) are generated
// from the Rust side; each struct here has one #[repr(C)] mirror in src/kernels/layout.rs.

struct Params {
    envs: u32,
    joint_states: u32,
    joint_actions: u32,
    robots: u32,
    s1: u32,
    obs_symbols: u32,
    mask_words: u32,
    blocks: u32,
    delta: f32,
    form: u32,
    step: u32,
    alpha0: f32,
    alpha_scale: f32,
    alpha_power: f32,
    _pad0: u32,
    _pad1: u32,
}

// One predecessor of a single-robot state under one action.
struct Pred {
    state: u32,
    p: f32,
}

struct KeyEntry {
    idx: u32,
    p: f32,
}

fn decode(x: u32) -> array<u32, MAX_ROBOTS> {
    var t: array<u32, MAX_ROBOTS>;
    var v = x;
    for (var i = 0u; i < params.robots; i++) {
        t[i] = v % params.s1;
        v = v / params.s1;
    }
    return t;
}

fn own_action(u: u32, i: u32) -> u32 {
    return (u >> (2u * i)) & 3u;
}

// Cells pairwise distinct.
fn valid(t: array<u32, MAX_ROBOTS>) -> bool {
    for (var i = 1u; i < params.robots; i++) {
        for (var j = 0u; j < i; j++) {
            if t[i] / 4u == t[j] / 4u {
                return false;
            }
        }
    }
    return true;
}
