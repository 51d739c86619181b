// Each belief's ABAP key: its KEY_LEN largest entries (ties to the lower joint state), zeros
// left out, unused slots NONE. One workgroup per environment: every invocation keeps a sorted
// list over its stride, then the lists are merged pairwise in workgroup memory.

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> belief: array<f32>;
@group(0) @binding(2) var<storage, read_write> keys: array<KeyEntry>;

var<workgroup> kidx: array<u32, KEY_BLOCK * KEY_LEN>;
var<workgroup> kp: array<f32, KEY_BLOCK * KEY_LEN>;

fn before(p: f32, i: u32, q: f32, j: u32) -> bool {
    return p > q || (p == q && i < j);
}

@compute @workgroup_size(KEY_BLOCK)
fn main(@builtin(local_invocation_index) li: u32, @builtin(workgroup_id) wg: vec3<u32>) {
    let e = wg.x;
    let base = e * params.joint_states;
    var ti: array<u32, KEY_LEN>;
    var tp: array<f32, KEY_LEN>;
    for (var k = 0u; k < KEY_LEN; k++) {
        ti[k] = NONE;
        tp[k] = 0.0;
    }
    for (var y = li; y < params.joint_states; y += KEY_BLOCK) {
        let b = belief[base + y];
        if b > 0.0 && before(b, y, tp[KEY_LEN - 1u], ti[KEY_LEN - 1u]) {
            var k = KEY_LEN - 1u;
            while k > 0u && before(b, y, tp[k - 1u], ti[k - 1u]) {
                tp[k] = tp[k - 1u];
                ti[k] = ti[k - 1u];
                k -= 1u;
            }
            tp[k] = b;
            ti[k] = y;
        }
    }
    for (var k = 0u; k < KEY_LEN; k++) {
        kidx[li * KEY_LEN + k] = ti[k];
        kp[li * KEY_LEN + k] = tp[k];
    }
    workgroupBarrier();
    for (var s = KEY_BLOCK / 2u; s > 0u; s >>= 1u) {
        if li < s {
            let a = li * KEY_LEN;
            let b = (li + s) * KEY_LEN;
            var i = 0u;
            var j = 0u;
            for (var k = 0u; k < KEY_LEN; k++) {
                if before(kp[a + i], kidx[a + i], kp[b + j], kidx[b + j]) {
                    ti[k] = kidx[a + i];
                    tp[k] = kp[a + i];
                    i += 1u;
                } else {
                    ti[k] = kidx[b + j];
                    tp[k] = kp[b + j];
                    j += 1u;
                }
            }
        }
        workgroupBarrier();
        if li < s {
            for (var k = 0u; k < KEY_LEN; k++) {
                kidx[li * KEY_LEN + k] = ti[k];
                kp[li * KEY_LEN + k] = tp[k];
            }
        }
        workgroupBarrier();
    }
    if li < KEY_LEN {
        keys[e * KEY_LEN + li] = KeyEntry(kidx[li], kp[li]);
    }
}
