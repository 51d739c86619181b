//! One kernel, run alone on buffers the caller fills: the kernel-by-kernel comparison of the
//! tests and the per-kernel timings of `caql bench`. Unlike the backend, it makes its
//! pipeline and buffers per call.

use super::resources::{bind, kernel, staging};
use super::{Access, Gpu, KernelSpec};
use wgpu::util::DeviceExt;

/// Runs `spec`'s entry point `entry` on one grid, `reps` times in one submission, with
/// `contents[i]` as the starting bytes of binding `i`. Returns every read-write binding's
/// bytes afterwards (others come back empty) and the seconds per dispatch.
pub fn run(
    gpu: &Gpu,
    spec: &KernelSpec,
    entry: usize,
    contents: &[&[u8]],
    grid: [u32; 3],
    reps: usize,
) -> (Vec<Vec<u8>>, f64) {
    assert_eq!(
        contents.len(),
        spec.bindings.len(),
        "{}: one buffer per binding",
        spec.name
    );
    let device = &gpu.device;
    let k = kernel(device, spec);
    let buffers: Vec<wgpu::Buffer> = contents
        .iter()
        .zip(spec.bindings)
        .map(|(bytes, access)| {
            let mut padded = bytes.to_vec();
            padded.resize(bytes.len().max(4).next_multiple_of(4), 0);
            device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some(spec.name),
                contents: &padded,
                usage: match access {
                    Access::Uniform => wgpu::BufferUsages::UNIFORM,
                    _ => wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
                },
            })
        })
        .collect();
    let refs: Vec<&wgpu::Buffer> = buffers.iter().collect();
    let bg = bind(device, &k, &refs);
    let reads: Vec<Option<wgpu::Buffer>> = spec
        .bindings
        .iter()
        .zip(&buffers)
        .map(|(a, b)| (*a == Access::ReadWrite).then(|| staging(device, "read", b.size() as usize)))
        .collect();
    let run_once = |reps: usize, copy: bool| {
        let mut enc = device.create_command_encoder(&Default::default());
        {
            let mut pass = enc.begin_compute_pass(&Default::default());
            pass.set_pipeline(&k.pipelines[entry]);
            pass.set_bind_group(0, &bg, &[]);
            for _ in 0..reps {
                pass.dispatch_workgroups(grid[0], grid[1], grid[2]);
            }
        }
        if copy {
            for (b, r) in buffers.iter().zip(&reads) {
                if let Some(r) = r {
                    enc.copy_buffer_to_buffer(b, 0, r, 0, None);
                }
            }
        }
        gpu.queue.submit([enc.finish()]);
        device
            .poll(wgpu::PollType::Wait {
                submission_index: None,
                timeout: None,
            })
            .expect("GPU device lost");
    };
    // The first dispatch's output is what the caller checks; the timed ones come after it.
    run_once(1, true);
    let mut out = Vec::new();
    for r in &reads {
        out.push(match r {
            Some(r) => {
                r.slice(..)
                    .map_async(wgpu::MapMode::Read, |res| res.expect("GPU readback failed"));
                device
                    .poll(wgpu::PollType::Wait {
                        submission_index: None,
                        timeout: None,
                    })
                    .expect("GPU device lost");
                let v = r.slice(..).get_mapped_range().expect("mapped").to_vec();
                r.unmap();
                v
            }
            None => Vec::new(),
        });
    }
    let secs = if reps > 0 {
        let t = std::time::Instant::now();
        run_once(reps, false);
        t.elapsed().as_secs_f64() / reps as f64
    } else {
        0.0
    };
    (out, secs)
}
