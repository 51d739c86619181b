// The joint transition, pulled: what `belief_in` puts on joint state y under joint action u.
// Used by belief_predict and by belief_normalise's zero-likelihood fallback, which share
// these bindings; each adds its own from 10 on.

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> pre_start: array<u32>;
@group(0) @binding(2) var<storage, read> pre: array<Pred>;
@group(0) @binding(3) var<storage, read> support: array<u32>;
@group(0) @binding(4) var<storage, read> likelihood: array<f32>;
@group(0) @binding(5) var<storage, read> actions: array<u32>;
@group(0) @binding(6) var<storage, read> obs: array<u32>;
@group(0) @binding(7) var<storage, read> skip: array<u32>;
@group(0) @binding(8) var<storage, read> belief_in: array<f32>;
@group(0) @binding(9) var<storage, read_write> belief_out: array<f32>;

// Two robots' possible end cells (staying included) intersect.
fn collides(t: array<u32, MAX_ROBOTS>, u: u32) -> bool {
    for (var i = 1u; i < params.robots; i++) {
        let si = (t[i] * 4u + own_action(u, i)) * 4u;
        for (var j = 0u; j < i; j++) {
            let sj = (t[j] * 4u + own_action(u, j)) * 4u;
            for (var a = 0u; a < 3u; a++) {
                let c = support[si + a];
                if c == NONE {
                    continue;
                }
                if c == support[sj] || c == support[sj + 1u] || c == support[sj + 2u] {
                    return true;
                }
            }
        }
    }
    return false;
}

fn pull(base: u32, y: u32, u: u32) -> f32 {
    let t = decode(y);
    if !valid(t) {
        return 0.0;
    }
    var sum = 0.0;
    if collides(t, u) {
        sum = belief_in[base + y];
    }
    var lo: array<u32, MAX_ROBOTS>;
    var hi: array<u32, MAX_ROBOTS>;
    var k: array<u32, MAX_ROBOTS>;
    for (var i = 0u; i < params.robots; i++) {
        let r = t[i] * 4u + own_action(u, i);
        lo[i] = pre_start[r];
        hi[i] = pre_start[r + 1u];
        if lo[i] == hi[i] {
            return sum;
        }
        k[i] = lo[i];
    }
    loop {
        var x: array<u32, MAX_ROBOTS>;
        var p = 1.0;
        var idx = 0u;
        var place = 1u;
        for (var i = 0u; i < params.robots; i++) {
            let e = pre[k[i]];
            x[i] = e.state;
            p *= e.p;
            idx += e.state * place;
            place *= params.s1;
        }
        if valid(x) && !collides(x, u) {
            let bx = belief_in[base + idx];
            if bx != 0.0 {
                sum += p * bx;
            }
        }
        var i = 0u;
        loop {
            if i == params.robots {
                return sum;
            }
            k[i] += 1u;
            if k[i] < hi[i] {
                break;
            }
            k[i] = lo[i];
            i += 1u;
        }
    }
    return sum;
}

fn likelihood_of(y: u32, obs_base: u32) -> f32 {
    let t = decode(y);
    var l = 1.0;
    for (var i = 0u; i < params.robots; i++) {
        l *= likelihood[t[i] * params.obs_symbols + obs[obs_base + i]];
    }
    return l;
}
