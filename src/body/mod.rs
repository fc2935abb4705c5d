//! Bodies: the 16-joint egocentric skeleton and the mappings from source skeletons to it.

pub mod easymocap;
pub mod joints;
pub mod mesh_io;
pub mod npz;
pub mod skeleton;
pub mod smpl;
