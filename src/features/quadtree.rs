//! ORB-SLAM2's quadtree keypoint distribution (`ORBextractor::DistributeOctTree`): the
//! detection area is cut into `round(width / height)` initial columns, nodes holding more
//! than one keypoint are split into four until there are at least `target` nodes (or no node
//! can be split further), the largest nodes being split first once the next full pass would
//! overshoot; each node then keeps its strongest keypoint.
//!
//! Differences from ORB-SLAM2, none changing which nodes exist: ties in the "split the largest
//! first" order are broken by node creation order (ORB-SLAM2 sorts by pointer address), and a
//! node keeps the first of equally strong keypoints in input order (as ORB-SLAM2 does).
//! The nodes live in one arena and their keypoints in one index array that each split
//! partitions in place (stable), so a frame allocates nothing once the scratch has grown.

/// A keypoint to distribute: position relative to the area's top-left corner and response.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Candidate {
    /// Column relative to the area's left edge.
    pub x: f32,
    /// Row relative to the area's top edge.
    pub y: f32,
    /// Corner response (larger is kept).
    pub response: f32,
}

#[derive(Clone, Copy, Debug)]
struct Node {
    x0: i32,
    x1: i32,
    y0: i32,
    y1: i32,
    start: usize,
    end: usize,
    alive: bool,
    /// Position in ORB-SLAM2's node list (children are pushed to the front).
    order: i64,
}

impl Node {
    fn len(&self) -> usize {
        self.end - self.start
    }
}

/// Reusable buffers of [`distribute`].
#[derive(Clone, Debug, Default)]
pub struct QuadtreeScratch {
    nodes: Vec<Node>,
    indices: Vec<u32>,
    partition: Vec<u32>,
    pass: Vec<usize>,
    expandable: Vec<(usize, usize)>,
    previous_expandable: Vec<(usize, usize)>,
}

struct Tree<'a> {
    candidates: &'a [Candidate],
    scratch: &'a mut QuadtreeScratch,
    alive: usize,
    front: i64,
}

impl Tree<'_> {
    fn push(&mut self, node: Node) -> usize {
        self.scratch.nodes.push(node);
        self.alive += 1;
        self.scratch.nodes.len() - 1
    }

    fn kill(&mut self, id: usize) {
        if self.scratch.nodes[id].alive {
            self.scratch.nodes[id].alive = false;
            self.alive -= 1;
        }
    }

    /// Splits node `id` into its four children, keeping the non-empty ones; returns the
    /// children with more than one keypoint (`(size, id)`) through `expandable`.
    fn divide(&mut self, id: usize, expandable: &mut Vec<(usize, usize)>) {
        let parent = self.scratch.nodes[id];
        let half_x = ((parent.x1 - parent.x0) as f32 / 2.0).ceil() as i32;
        let half_y = ((parent.y1 - parent.y0) as f32 / 2.0).ceil() as i32;
        let (mid_x, mid_y) = (parent.x0 + half_x, parent.y0 + half_y);
        let bounds = [
            (parent.x0, mid_x, parent.y0, mid_y),
            (mid_x, parent.x1, parent.y0, mid_y),
            (parent.x0, mid_x, mid_y, parent.y1),
            (mid_x, parent.x1, mid_y, parent.y1),
        ];
        // Stable counting partition of the parent's range into the four quadrants.
        let (mid_xf, mid_yf) = (mid_x as f32, mid_y as f32);
        let quadrant = |c: &Candidate| -> usize {
            usize::from(c.x >= mid_xf) + 2 * usize::from(c.y >= mid_yf)
        };
        let mut counts = [0usize; 4];
        for &i in &self.scratch.indices[parent.start..parent.end] {
            counts[quadrant(&self.candidates[i as usize])] += 1;
        }
        let mut starts = [0usize; 4];
        let mut position = parent.start;
        for (s, &c) in starts.iter_mut().zip(&counts) {
            *s = position;
            position += c;
        }
        self.scratch.partition.clear();
        self.scratch
            .partition
            .extend_from_slice(&self.scratch.indices[parent.start..parent.end]);
        let mut cursor = starts;
        for k in 0..self.scratch.partition.len() {
            let i = self.scratch.partition[k];
            let q = quadrant(&self.candidates[i as usize]);
            self.scratch.indices[cursor[q]] = i;
            cursor[q] += 1;
        }
        self.kill(id);
        for q in 0..4 {
            if counts[q] == 0 {
                continue;
            }
            let (x0, x1, y0, y1) = bounds[q];
            self.front -= 1;
            let child = self.push(Node {
                x0,
                x1,
                y0,
                y1,
                start: starts[q],
                end: starts[q] + counts[q],
                alive: true,
                order: self.front,
            });
            if counts[q] > 1 {
                expandable.push((counts[q], child));
            }
        }
    }
}

/// Distributes `candidates` (positions relative to an area of `width × height`) over the
/// area with ORB-SLAM2's quadtree and returns the indices of the kept ones (about `target`,
/// possibly up to 3 more, or fewer when there are not enough), in ORB-SLAM2's node-list order.
pub fn distribute(
    candidates: &[Candidate],
    width: f32,
    height: f32,
    target: usize,
    scratch: &mut QuadtreeScratch,
    kept: &mut Vec<usize>,
) {
    kept.clear();
    if candidates.is_empty() || target == 0 || width <= 0.0 || height <= 0.0 {
        return;
    }
    scratch.nodes.clear();
    scratch.indices.clear();
    let initial = ((width / height).round() as usize).max(1);
    let column_width = width / initial as f32;
    // Initial columns and the assignment of keypoints to them (stable by input order).
    let mut column_counts = vec![0usize; initial];
    let column_of = |c: &Candidate| ((c.x / column_width) as usize).min(initial - 1);
    for c in candidates {
        column_counts[column_of(c)] += 1;
    }
    let mut column_starts = vec![0usize; initial];
    let mut position = 0;
    for (s, &count) in column_starts.iter_mut().zip(&column_counts) {
        *s = position;
        position += count;
    }
    scratch.indices.resize(candidates.len(), 0);
    let mut cursor = column_starts.clone();
    for (i, c) in candidates.iter().enumerate() {
        let column = column_of(c);
        scratch.indices[cursor[column]] = i as u32;
        cursor[column] += 1;
    }
    let mut tree = Tree {
        candidates,
        scratch,
        alive: 0,
        front: 0,
    };
    for column in 0..initial {
        if column_counts[column] == 0 {
            continue;
        }
        tree.push(Node {
            x0: (column_width * column as f32) as i32,
            x1: (column_width * (column + 1) as f32) as i32,
            y0: 0,
            y1: height as i32,
            start: column_starts[column],
            end: column_starts[column] + column_counts[column],
            alive: true,
            order: column as i64,
        });
    }

    let mut expandable = std::mem::take(&mut tree.scratch.expandable);
    let mut previous = std::mem::take(&mut tree.scratch.previous_expandable);
    let mut pass = std::mem::take(&mut tree.scratch.pass);
    loop {
        let previous_size = tree.alive;
        expandable.clear();
        pass.clear();
        pass.extend(
            tree.scratch
                .nodes
                .iter()
                .enumerate()
                .filter(|(_, n)| n.alive && n.len() > 1)
                .map(|(id, _)| id),
        );
        for &id in &pass {
            tree.divide(id, &mut expandable);
        }
        if tree.alive >= target || tree.alive == previous_size {
            break;
        }
        if tree.alive + 3 * expandable.len() > target {
            // Split the largest nodes first until the target is reached.
            loop {
                let previous_size = tree.alive;
                std::mem::swap(&mut previous, &mut expandable);
                expandable.clear();
                previous.sort_unstable();
                for &(_, id) in previous.iter().rev() {
                    tree.divide(id, &mut expandable);
                    if tree.alive >= target {
                        break;
                    }
                }
                if tree.alive >= target || tree.alive == previous_size {
                    break;
                }
            }
            break;
        }
    }

    // Each node keeps its strongest keypoint (the first of equals in input order).
    pass.clear();
    pass.extend(
        tree.scratch
            .nodes
            .iter()
            .enumerate()
            .filter(|(_, n)| n.alive)
            .map(|(id, _)| id),
    );
    let nodes = &tree.scratch.nodes;
    pass.sort_unstable_by_key(|&id| nodes[id].order);
    for &id in &pass {
        let node = &nodes[id];
        let mut best = tree.scratch.indices[node.start] as usize;
        for &i in &tree.scratch.indices[node.start + 1..node.end] {
            let i = i as usize;
            let (r, rb) = (candidates[i].response, candidates[best].response);
            if r > rb || (r == rb && i < best) {
                best = i;
            }
        }
        kept.push(best);
    }
    tree.scratch.expandable = expandable;
    tree.scratch.previous_expandable = previous;
    tree.scratch.pass = pass;
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid_candidates(w: usize, h: usize, step: usize) -> Vec<Candidate> {
        let mut out = Vec::new();
        for y in (0..h).step_by(step) {
            for x in (0..w).step_by(step) {
                out.push(Candidate {
                    x: x as f32,
                    y: y as f32,
                    response: ((x * 7 + y * 13) % 50) as f32,
                });
            }
        }
        out
    }

    #[test]
    fn keeps_about_the_target_and_spreads_over_the_area() {
        let candidates = grid_candidates(600, 440, 2);
        let mut scratch = QuadtreeScratch::default();
        let mut kept = Vec::new();
        distribute(&candidates, 600.0, 440.0, 200, &mut scratch, &mut kept);
        assert!(
            (200..=203).contains(&kept.len()),
            "kept {} for a target of 200",
            kept.len()
        );
        let mut cells = [[false; 6]; 6];
        for &i in &kept {
            let c = candidates[i];
            cells[(c.y / 440.0 * 6.0) as usize][(c.x / 600.0 * 6.0) as usize] = true;
        }
        assert!(
            cells.iter().flatten().all(|&c| c),
            "every 6×6 cell has a keypoint"
        );
        let mut unique = kept.clone();
        unique.sort_unstable();
        unique.dedup();
        assert_eq!(unique.len(), kept.len());
    }

    #[test]
    fn keeps_everything_when_there_are_fewer_candidates_than_the_target() {
        let candidates = grid_candidates(100, 100, 20);
        let mut kept = Vec::new();
        distribute(
            &candidates,
            100.0,
            100.0,
            1000,
            &mut QuadtreeScratch::default(),
            &mut kept,
        );
        assert_eq!(kept.len(), candidates.len());
    }

    #[test]
    fn a_node_keeps_its_strongest_keypoint() {
        let candidates = vec![
            Candidate {
                x: 10.0,
                y: 10.0,
                response: 5.0,
            },
            Candidate {
                x: 11.0,
                y: 10.0,
                response: 9.0,
            },
            Candidate {
                x: 90.0,
                y: 90.0,
                response: 1.0,
            },
        ];
        let mut kept = Vec::new();
        distribute(
            &candidates,
            100.0,
            100.0,
            2,
            &mut QuadtreeScratch::default(),
            &mut kept,
        );
        kept.sort_unstable();
        assert_eq!(kept, vec![1, 2]);
    }
}
