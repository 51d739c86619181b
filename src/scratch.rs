//! Small work buffers on the stack, with the heap only past their size: the rules and the keys
//! make one per decision or per belief, thousands a step.

/// `len` copies of `fill`, in `stack` when it is long enough, else in `heap`.
#[inline]
pub fn stack_or_heap<'a, T: Copy>(
    stack: &'a mut [T],
    heap: &'a mut Vec<T>,
    len: usize,
    fill: T,
) -> &'a mut [T] {
    if len <= stack.len() {
        let on_stack = &mut stack[..len];
        on_stack.fill(fill);
        on_stack
    } else {
        heap.clear();
        heap.resize(len, fill);
        heap
    }
}
